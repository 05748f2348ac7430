//! `cmt validate` on the valid fixture and on one mutated copy per error class: exit 2 with an error
//! that names the key path and the line; and random truncations / mutations never crash the loader.

use std::path::PathBuf;
use std::process::Command;

use proptest::prelude::*;

const VALID: &str = include_str!("data/valid.toml");

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cmt"))
}

fn tmp_dir() -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bad_input");
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// Run `cmt validate` on `text`; returns (exit code, stdout, stderr, file path).
fn validate_text(file: &str, text: &str) -> (Option<i32>, String, String, String) {
    let path = tmp_dir().join(file);
    std::fs::write(&path, text).expect("write scenario");
    let out = bin().arg("validate").arg(&path).output().expect("run cmt");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        path.display().to_string(),
    )
}

/// 1-based line of the first occurrence of `marker` in `text`.
fn line_of(text: &str, marker: &str) -> usize {
    let pos = text
        .find(marker)
        .unwrap_or_else(|| panic!("marker {marker:?} not in text"));
    text[..pos].matches('\n').count() + 1
}

/// One mutation: replace the (unique) text `from` by `to`; the error must name `key` on the line of
/// `marker` (in the mutated text) plus `offset`.
struct Case {
    name: &'static str,
    from: &'static str,
    to: &'static str,
    key: &'static str,
    marker: &'static str,
    offset: isize,
    /// A phrase the message must contain.
    says: &'static str,
}

const fn case(
    name: &'static str,
    from: &'static str,
    to: &'static str,
    key: &'static str,
    marker: &'static str,
    says: &'static str,
) -> Case {
    Case {
        name,
        from,
        to,
        key,
        marker,
        offset: 0,
        says,
    }
}

fn cases() -> Vec<Case> {
    vec![
        // TOML syntax
        case("syntax", "duration_s = 1200.0", "duration_s = 1200.0 oops", "duration_s", "duration_s", "TOML syntax error"),
        case("syntax_array", "rate_deg_s = [0.75, 0.75, 1.0]", "rate_deg_s = [0.75, 0.75 1.0]", "limits.RCS.rate_deg_s", "rate_deg_s = [0.75", "TOML syntax error"),
        case("duplicate_toml_key", "name = \"C3\"\n", "name = \"C3\"\nname = \"C4\"\n", "inertial_vector[2]", "name = \"C4\"", "duplicate key"),
        // missing required keys
        Case {
            offset: -1,
            ..case("missing_half_angle", "half_angle_deg = 45.0\n", "", "constraint[1].half_angle_deg", "name = \"B\"", "missing required key `half_angle_deg`")
        },
        case("missing_duration", "duration_s = 1200.0\n", "", "duration_s", "# Table 2", "missing required key `duration_s`"),
        Case {
            offset: -1,
            ..case("missing_direction", "direction = [0.0, -0.9662, 0.2588]\n", "", "inertial_vector[2].direction", "name = \"C3\"", "missing required key `direction`")
        },
        case("missing_accel", "accel_deg_s2 = [0.02, 0.02, 0.04]\n", "", "limits.RCS.accel_deg_s2", "[limits.RCS]", "missing"),
        Case {
            offset: -1,
            ..case("missing_slew_to", "to = [0.0, 0.0, 0.3827, 0.9239]\n", "", "acm.segment[0].to", "kind = \"slew\"", "missing")
        },
        Case {
            offset: -1,
            ..case("missing_point_target", "target = \"C1\"\n", "", "acm.segment[2].target", "kind = \"point\"", "missing")
        },
        // unknown / misspelt keys
        case("misspelt_key", "half_angle_deg = 15.0", "half_angel_deg = 15.0", "constraint[2].half_angel_deg", "half_angel_deg", "did you mean `half_angle_deg`"),
        case("unknown_section", "[cmt]\nk_gain", "[cmtt]\nk_gain", "cmtt", "[cmtt]", "did you mean `cmt`"),
        case("misspelt_plant_key", "damping = 0.7", "dampning = 0.7", "plant.dampning", "dampning", "did you mean `damping`"),
        case("unknown_top_key", "duration_s = 1200.0", "duration_s = 1200.0\ncolour = 3", "colour", "colour", "unknown key"),
        case("key_of_other_kind", "duration_s = 60.0", "duration_s = 60.0\nto = [0.0, 0.0, 0.0, 1.0]", "acm.segment[4].to", "to = [0.0, 0.0, 0.0, 1.0]", "for a `scan` segment"),
        case("misspelt_param", "lookahead_s = 4.0", "look_ahead_s = 4.0", "cmt.look_ahead_s", "look_ahead_s", "did you mean `lookahead_s`"),
        case("misspelt_knot_key", "{ t_s = 600.0,", "{ ts = 600.0,", "inertial_vector[3].table[1].ts", "ts = 600.0", "unknown key"),
        // wrong types
        case("string_for_number", "duration_s = 1200.0", "duration_s = \"1200\"", "duration_s", "duration_s", "expected a number, found string"),
        case("string_for_bool", "enabled = true", "enabled = \"yes\"", "plant.enabled", "enabled", "expected true or false"),
        case("number_for_string", "celestial = \"C3\"", "celestial = 3", "constraint[2].celestial", "celestial = 3", "expected a string"),
        case("table_for_array", "[[body_vector]]\nname = \"B2\"", "[body_vector]\nname = \"B2\"", "body_vector", "[body_vector]\nname = \"B2\"", "TOML syntax error"),
        case("number_in_vector", "direction = [0.0, 0.0, 1.0]", "direction = [0.0, \"y\", 1.0]", "inertial_vector[0].direction[1]", "\"y\"", "expected a number"),
        // zero, non-finite, wrong-length vectors and quaternions
        case("zero_vector", "direction = [0.0, 0.0, -1.0]", "direction = [0.0, 0.0, 0.0]", "body_vector[2].direction", "direction = [0.0, 0.0, 0.0]", "zero vector"),
        case("nan_vector", "direction = [0.0, 0.0, 1.0]", "direction = [0.0, nan, 1.0]", "inertial_vector[0].direction[1]", "nan", "finite"),
        case("inf_rate", "angular_velocity_deg_s = [0.0, 0.0, 0.001]", "angular_velocity_deg_s = [0.0, 0.0, inf]", "inertial_vector[1].angular_velocity_deg_s[2]", "inf]", "finite"),
        case("short_vector", "direction = [-0.2418, 0.6645, 0.7071]", "direction = [-0.2418, 0.6645]", "body_vector[0].direction", "direction = [-0.2418, 0.6645]", "expected 3 numbers, found 2"),
        case("zero_quaternion", "initial_attitude = [0.0, 0.0, 0.0, 1.0]", "initial_attitude = [0.0, 0.0, 0.0, 0.0]", "acm.initial_attitude", "initial_attitude", "zero quaternion"),
        case("short_quaternion", "to = [0.0, 0.0, 0.3827, 0.9239]", "to = [0.0, 0.3827, 0.9239]", "acm.segment[0].to", "to = [", "expected 4 numbers"),
        case("zero_knot", "{ t_s = 1200.0, direction = [0.9994, 0.0349, 0.0] }", "{ t_s = 1200.0, direction = [0, 0, 0] }", "inertial_vector[3].table[2].direction", "[0, 0, 0]", "zero vector"),
        // unknown vector names
        case("unknown_celestial", "celestial = \"C3\"", "celestial = \"C4\"", "constraint[2].celestial", "\"C4\"", "unknown inertial vector \"C4\""),
        case("unknown_body", "body = \"B2\"\nhalf_angle_deg = 15.0", "body = \"B9\"\nhalf_angle_deg = 15.0", "constraint[2].body", "\"B9\"", "unknown body vector \"B9\""),
        case("unknown_segment_target", "target = \"C1\"", "target = \"C9\"", "acm.segment[2].target", "\"C9\"", "unknown inertial vector"),
        case("unknown_segment_body", "body = \"B2\"\ntarget", "body = \"B7\"\ntarget", "acm.segment[2].body", "\"B7\"", "unknown body vector"),
        // duplicate names
        case("duplicate_inertial", "name = \"C3\"", "name = \"C2\"", "inertial_vector[2].name", "name = \"C2\"\ndirection = [0.0, -0.9662", "duplicate inertial vector name"),
        case("duplicate_body", "name = \"RADIATOR\"", "name = \"B1\"", "body_vector[2].name", "name = \"B1\"\ndirection = [0.0, 0.0, -1.0]", "duplicate body vector name"),
        case("duplicate_constraint_name", "name = \"C\"\n", "name = \"A\"\n", "constraint[2].name", "name = \"A\"\ncelestial = \"C3\"", "already exists"),
        // angles out of (0, 180) deg
        case("half_angle_180", "half_angle_deg = 30.0", "half_angle_deg = 180.0", "constraint[0].half_angle_deg", "180.0", "not in (0, 180) deg"),
        case("half_angle_zero", "half_angle_deg = 30.0", "half_angle_deg = 0", "constraint[0].half_angle_deg", "half_angle_deg = 0", "not in (0, 180) deg"),
        case("half_angle_negative", "half_angle_deg = 20.0", "half_angle_deg = -20.0", "constraint[3].half_angle_deg", "-20.0", "not in (0, 180) deg"),
        // negative times or rates
        case("negative_max_time", "max_time_s = 50.0", "max_time_s = -1.0", "constraint[2].max_time_s", "max_time_s = -1.0", "must not be negative"),
        case("negative_decay", "decay_rate = 1.2", "decay_rate = -1.2", "constraint[2].decay_rate", "-1.2", "must not be negative"),
        case("negative_hold", "duration_s = 100.0", "duration_s = -100.0", "acm.segment[1].duration_s", "-100.0", "must not be negative"),
        case("negative_slew_rate", "kind = \"slew\"\nto = [0.0, 0.0, 0.3827, 0.9239]\nmax_rate_deg_s = 0.5", "kind = \"slew\"\nto = [0.0, 0.0, 0.3827, 0.9239]\nmax_rate_deg_s = -0.5", "acm.segment[0].max_rate_deg_s", "-0.5", "must be > 0"),
        case("zero_point_accel", "target = \"C1\"\nmax_rate_deg_s = 0.5\nmax_accel_deg_s2 = 0.01", "target = \"C1\"\nmax_rate_deg_s = 0.5\nmax_accel_deg_s2 = 0", "acm.segment[2].max_accel_deg_s2", "max_accel_deg_s2 = 0\n", "must be > 0"),
        case("negative_scan_accel", "accel_deg_s2 = 0.005", "accel_deg_s2 = -0.005", "acm.segment[4].accel_deg_s2", "-0.005", "must not be negative"),
        case("negative_ground_time", "t_s = 500.0", "t_s = -5.0", "ground_command[3].t_s", "t_s = -5.0", "must not be negative"),
        case("ground_after_end", "t_s = 500.0", "t_s = 5000.0", "ground_command[3].t_s", "t_s = 5000.0", "after the end"),
        case("negative_knot_time", "{ t_s = 0.0,", "{ t_s = -1.0,", "inertial_vector[3].table[0].t_s", "t_s = -1.0", "must not be negative"),
        case("knots_not_increasing", "{ t_s = 1200.0,", "{ t_s = 600.0,", "inertial_vector[3].table[2].t_s", "{ t_s = 600.0, direction = [0.9994", "increase strictly"),
        // unknown enumeration strings
        case("unknown_type", "type = \"DETECT\"", "type = \"DETEKT\"", "constraint[3].type", "DETEKT", "accepted: AVOID, DETECT, OFF"),
        case("lower_case_type", "type = \"DETECT\"", "type = \"detect\"", "constraint[3].type", "\"detect\"", "upper case"),
        case("unknown_drop_keep", "drop_keep = \"DROP\"", "drop_keep = \"DORP\"", "constraint[3].drop_keep", "DORP", "accepted: KEEP, DROP"),
        case("unknown_controller", "controller = \"RCS\"", "controller = \"RCX\"", "limits.controller", "RCX", "accepted: RWA, RCS"),
        case("unknown_kind", "kind = \"scan\"", "kind = \"scam\"", "acm.segment[4].kind", "scam", "accepted: slew, hold, point, scan"),
        case("unknown_expect", "expect = \"reject\"", "expect = \"refuse\"", "ground_command[2].expect", "refuse", "accepted: accept, reject"),
        // duration
        case("duration_zero", "duration_s = 1200.0", "duration_s = 0.0", "duration_s", "duration_s", "must be > 0"),
        case("duration_negative", "duration_s = 1200.0", "duration_s = -3", "duration_s", "duration_s", "must be > 0"),
        case("duration_inf", "duration_s = 1200.0", "duration_s = inf", "duration_s", "duration_s", "finite"),
        case("duration_nan", "duration_s = 1200.0", "duration_s = nan", "duration_s", "duration_s", "finite"),
        // ellipsoid semi-axes
        case("zero_semi_axis", "rate_deg_s = [0.75, 0.75, 1.0]", "rate_deg_s = [0.75, 0.0, 1.0]", "limits.RCS.rate_deg_s[1]", "[0.75, 0.0, 1.0]", "must be > 0"),
        case("negative_semi_axis", "accel_deg_s2 = [0.0015, 0.0015, 0.0035]", "accel_deg_s2 = [0.0015, 0.0015, -0.0035]", "limits.RWA.accel_deg_s2[2]", "-0.0035", "must be > 0"),
        // ground command syntax
        case("ground_unknown_verb", "command = \"controller RWA\"", "command = \"controler RWA\"", "ground_command[3].command", "controler", "did you mean `controller`"),
        case("ground_bad_number", "half_angle_deg=16\"", "half_angle_deg=abc\"", "ground_command[0].command", "abc", "`half_angle_deg=abc`"),
        case("ground_unknown_key", "type=DETECT\"", "kind=DETECT\"", "ground_command[1].command", "kind=DETECT", "unknown key `kind`"),
        case("ground_missing_key", "half_angle_deg=10\"\nexpect = \"reject\"", "\"\nexpect = \"reject\"", "ground_command[2].command", "celestial=MOON", "missing required key `half_angle_deg=`"),
        // parameters, plant and other checks
        case("param_out_of_range", "k_gain = 0.05", "k_gain = 5.0", "cmt.k_gain", "k_gain", "0 < K·2 s < 4"),
        case("param_cross_check", "keep_margin_mrad = 0.3", "keep_margin_mrad = 3.0", "cmt.keep_margin_mrad", "keep_margin_mrad", "follow margin must exceed keep margin"),
        case("plant_negative_inertia", "inertia_kg_m2 = [8780.0, 9050.0, 3770.0]", "inertia_kg_m2 = [8780.0, -9050.0, 3770.0]", "plant.inertia_kg_m2[1]", "inertia_kg_m2", "must be > 0"),
        case("plant_zero_bandwidth", "bandwidth_rad_s = 0.5", "bandwidth_rad_s = 0.0", "plant.bandwidth_rad_s", "bandwidth_rad_s", "must be > 0"),
        case("rate_with_table", "table = [", "angular_velocity_deg_s = [0.0, 0.0, 1.0]\ntable = [", "inertial_vector[3].angular_velocity_deg_s", "angular_velocity_deg_s = [0.0, 0.0, 1.0]", "only allowed with `direction`"),
        case("direction_and_table", "table = [", "direction = [1.0, 0.0, 0.0]\ntable = [", "inertial_vector[3].table", "table = [", "not both"),
        case("opposite_knots", "{ t_s = 600.0, direction = [0.9998, 0.0175, 0.0] }", "{ t_s = 600.0, direction = [-1.0, 0.0, 0.0] }", "inertial_vector[3].table[1].direction", "[-1.0, 0.0, 0.0]", "opposite"),
        case("target_and_direction", "target = \"C1\"", "target = \"C1\"\ntarget_direction = [1.0, 0.0, 0.0]", "acm.segment[2].target_direction", "target_direction = [1.0, 0.0, 0.0]\nmax_rate_deg_s = 0.5\nmax_accel_deg_s2 = 0.01\n\n[[acm.segment]]\nkind = \"point\"", "not both"),
        case("bad_name_char", "name = \"RADIATOR\"", "name = \"RAD/IATOR\"", "body_vector[2].name", "RAD/IATOR", "name contains '/'"),
        case("empty_scenario_name", "name = \"table2-extended\"", "name = \"  \"", "name", "name = \"  \"", "must not be empty"),
    ]
}

#[test]
fn valid_fixture_validates() {
    let (code, stdout, stderr, _) = validate_text("valid.toml", VALID);
    assert_eq!(code, Some(0), "stdout: {stdout}\nstderr: {stderr}");
    assert!(stdout.contains("table2-extended"), "{stdout}");
    assert!(stdout.contains("constraints       4"), "{stdout}");
    assert!(stdout.contains("ground commands   4"), "{stdout}");
}

#[test]
fn each_error_class_names_key_and_line() {
    let mut failures = Vec::new();
    for c in cases() {
        assert_eq!(
            VALID.matches(c.from).count(),
            1,
            "case {}: `from` must occur exactly once in the fixture",
            c.name
        );
        let text = VALID.replacen(c.from, c.to, 1);
        let line = (line_of(&text, c.marker) as isize + c.offset) as usize;
        let (code, stdout, stderr, path) = validate_text(&format!("{}.toml", c.name), &text);
        let want_where = format!("{path}:{line}:");
        let want_key = format!(" {}: ", c.key);
        let ok = code == Some(2)
            && stderr.contains(&want_where)
            && stderr.contains(&want_key)
            && stderr.contains(c.says)
            && stdout.is_empty();
        if !ok {
            failures.push(format!(
                "case {}: exit {code:?}, want 2 with `{want_where}`, `{want_key}`, `{}`\n  stderr: {}",
                c.name,
                c.says,
                stderr.trim()
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn eleventh_constraint_is_rejected_at_its_header() {
    let mut extra = String::new();
    for k in 0..7 {
        extra.push_str(&format!(
            "[[constraint]]\nname = \"X{k}\"\ncelestial = \"C1\"\nbody = \"B2\"\nhalf_angle_deg = 5.0\n\n"
        ));
    }
    // 4 in the fixture + 6 = 10 is fine
    let ten = VALID.replacen(
        "[acm]",
        &format!("{}[acm]", &extra[..extra.len() / 7 * 6]),
        1,
    );
    let (code, _, stderr, _) = validate_text("ten_constraints.toml", &ten);
    assert_eq!(code, Some(0), "{stderr}");
    let eleven = VALID.replacen("[acm]", &format!("{extra}[acm]"), 1);
    let line = line_of(&eleven, "name = \"X6\"") - 1;
    let (code, _, stderr, path) = validate_text("eleven_constraints.toml", &eleven);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains(&format!("{path}:{line}:")), "{stderr}");
    assert!(stderr.contains(" constraint[10]: "), "{stderr}");
    assert!(stderr.contains("at most 10"), "{stderr}");
}

#[test]
fn unreadable_file_and_usage_errors_exit_2() {
    let out = bin()
        .args(["validate", "/nonexistent/scenario.toml"])
        .output()
        .expect("run cmt");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/scenario.toml"), "{stderr}");
    for args in [
        &["validate"][..],
        &["frobnicate"][..],
        &[][..],
        &["validate", "a", "b"][..],
    ] {
        let out = bin().args(args).output().expect("run cmt");
        assert_eq!(out.status.code(), Some(2), "args {args:?}");
    }
    let out = bin().arg("--help").output().expect("run cmt");
    assert_eq!(out.status.code(), Some(0));
    // not UTF-8
    let path = tmp_dir().join("binary.toml");
    std::fs::write(&path, [0xffu8, 0xfe, b'=', b'\n']).expect("write");
    let out = bin().arg("validate").arg(&path).output().expect("run cmt");
    assert_eq!(out.status.code(), Some(2));
}

/// Small deterministic generator (no dependency needed for this loop).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 33
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const NOISE: &[&str] = &[
    "[",
    "]",
    "{",
    "}",
    "=",
    "\"",
    "'",
    ",",
    ".",
    "-",
    "0",
    "1e309",
    "nan",
    "inf",
    "\n",
    "#",
    "[[",
    "]]",
    " ",
    "x",
    "true",
    "1979-05-27",
    "\\",
    "\u{e9}",
    "[[constraint]]\n",
    "kind = \"point\"\n",
];

fn mutate(text: &str, rng: &mut Lcg) -> String {
    let bytes = text.len();
    let mut at = rng.below(bytes + 1);
    while !text.is_char_boundary(at) {
        at -= 1;
    }
    let (head, tail) = text.split_at(at);
    let lines: Vec<&str> = text.lines().collect();
    let kind = if lines.is_empty() {
        rng.below(3)
    } else {
        rng.below(5)
    };
    match kind {
        0 => head.to_string(),
        1 => {
            let mut skip = rng.below(12) + 1;
            let mut t = tail;
            while skip > 0 && !t.is_empty() {
                let mut c = t.chars();
                c.next();
                t = c.as_str();
                skip -= 1;
            }
            format!("{head}{t}")
        }
        2 => format!("{head}{}{tail}", NOISE[rng.below(NOISE.len())]),
        3 => {
            let i = rng.below(lines.len());
            let j = rng.below(lines.len());
            let mut out: Vec<&str> = lines.clone();
            out.swap(i, j);
            out.join("\n")
        }
        _ => {
            let i = rng.below(lines.len());
            let mut out: Vec<&str> = lines.clone();
            if rng.below(2) == 0 {
                out.insert(i, lines[i]);
            } else {
                out.remove(i);
            }
            out.join("\n")
        }
    }
}

#[test]
fn random_mutations_of_the_binary_input_exit_0_or_2() {
    let mut rng = Lcg(0x5eed_cafe);
    let mut seen = [0usize; 2];
    for k in 0..200 {
        let mut text = VALID.to_string();
        for _ in 0..=rng.below(3) {
            text = mutate(&text, &mut rng);
        }
        let (code, _, stderr, path) = validate_text(&format!("fuzz_{}.toml", k % 8), &text);
        match code {
            Some(0) => seen[0] += 1,
            Some(2) => {
                seen[1] += 1;
                assert!(
                    stderr.starts_with(&format!("error: {path}:")),
                    "case {k}: error does not name the file: {stderr}"
                );
            }
            other => panic!("case {k}: exit {other:?} (stderr {stderr}) for input:\n{text}"),
        }
    }
    assert!(seen[1] > 50, "too few rejections: {seen:?}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1024, ..ProptestConfig::default() })]

    /// In-process: the loader returns Ok or Err for any mutation, never panics, and errors carry a line.
    #[test]
    fn loader_never_panics(seed in any::<u64>(), rounds in 1usize..4) {
        let mut rng = Lcg(seed);
        let mut text = VALID.to_string();
        for _ in 0..rounds {
            text = mutate(&text, &mut rng);
        }
        if let Err(e) = cmt::scenario::Scenario::from_str(&text, "fuzz.toml") {
            prop_assert!(e.line >= 1, "no line in {e}");
            prop_assert!(!e.key.is_empty(), "no key in {e}");
        }
    }

    /// Arbitrary text, not only mutations of a valid file.
    #[test]
    fn loader_never_panics_on_arbitrary_text(text in "\\PC{0,300}") {
        let _ = cmt::scenario::Scenario::from_str(&text, "any.toml");
    }
}
