//! The one text syntax for ground commands, shared by the scenario file's `[[ground_command]]` entries
//! and the `cmt ground DIR COMMAND…` command line.
//!
//! ```text
//! add NAME celestial=C body=B half_angle_deg=X [max_time_s=T] [decay_rate=R]
//!          [type=AVOID|DETECT|OFF] [drop_keep=KEEP|DROP] [sun=true|false]
//! modify NAME [name=NEW] [celestial=C] [body=B] [half_angle_deg=X] [max_time_s=T] [decay_rate=R]
//!             [type=..] [drop_keep=..] [sun=..]            (at least one key)
//! remove NAME
//! controller RWA|RCS
//! ellipsoid RWA|RCS rate_deg_s=a,b,c accel_deg_s2=a,b,c   (both keys required)
//! param KEY=VALUE                                          (KEY a `[cmt]` parameter name)
//! ```
//!
//! - Verbs and the values of `type`, `drop_keep`, `sun` and the controller are case-insensitive; keys
//!   are exact (lower case) and may come in any order, each at most once.
//! - Units are the scenario file's: degrees for `half_angle_deg`, deg/s and deg/s² for the ellipsoid
//!   semi-axes, milliradians for the `_mrad` parameters, seconds and s/s otherwise. The
//!   [`GroundCommand`] carries SI values (rad, rad/s, rad/s², s).
//! - `add` defaults: `max_time_s=0` (hard cone), `decay_rate=0`, `type=AVOID`, `drop_keep=KEEP`,
//!   `sun` true exactly when the celestial vector is named `SUN`.
//! - `modify` sets the [`modify`] mask bit of each key given; the other fields of `entry` stay zero.
//! - A name containing spaces is written in double quotes (`remove "const 1"`, `name="const 1"`);
//!   [`parse_ground_str`] removes the quotes, [`parse_ground`] takes already-split words (a shell has
//!   removed them).
//! - Numbers are anything Rust's `f64` parser reads, `inf` and `nan` included: this layer checks syntax
//!   and converts units only. Vector names, ranges and finiteness are checked by CMT when it executes the
//!   command, so that a scenario can contain commands CMT must reject.
//! - `seq` is left 0: whoever sends the command numbers it.
//!
//! [`describe`] prints a command back in this syntax; `parse_ground_str(&describe(&c)) == Ok(c)` for
//! every command `parse_ground` produced (describe picks the shortest decimal that converts back to the
//! very same SI value).

use ipc_types::{
    modify, ConstraintEntry, ConstraintType, Controller, DropKeep, Ellipsoids, GroundCommand,
    GroundOp, Name, ParamId,
};

/// The verbs, for messages.
pub const VERBS: &[&str] = &[
    "add",
    "modify",
    "remove",
    "controller",
    "ellipsoid",
    "param",
];

/// Constraint attribute keys of `add` (all but `name`) and `modify`, in [`modify`] bit order.
const ENTRY_KEYS: &[(&str, u32)] = &[
    ("name", modify::NAME),
    ("celestial", modify::CELESTIAL),
    ("body", modify::BODY),
    ("half_angle_deg", modify::HALF_ANGLE),
    ("max_time_s", modify::MAX_TIME),
    ("decay_rate", modify::DECAY_RATE),
    ("type", modify::TYPE),
    ("drop_keep", modify::DROP_KEEP),
    ("sun", modify::SUN),
];

/// Degrees (file and command text) to radians.
pub fn deg_to_rad(x: f64) -> f64 {
    x.to_radians()
}

/// Milliradians (file and command text) to radians.
pub fn mrad_to_rad(x: f64) -> f64 {
    x / 1000.0
}

/// The SI value of a parameter given in the file's unit (`_mrad` keys are milliradians).
pub fn param_to_si(id: ParamId, v: f64) -> f64 {
    if id.as_str().ends_with("_mrad") {
        mrad_to_rad(v)
    } else {
        v
    }
}

/// Parse one command given as words (as from a command line).
pub fn parse_ground(words: &[&str]) -> Result<GroundCommand, String> {
    let Some((verb, args)) = words.split_first() else {
        return Err(format!(
            "empty ground command; expected one of {}",
            VERBS.join(", ")
        ));
    };
    match verb.to_ascii_lowercase().as_str() {
        "add" => parse_add(args),
        "modify" => parse_modify(args),
        "remove" => {
            let name = one_name("remove", args)?;
            Ok(GroundCommand {
                op: GroundOp::RemoveConstraint.code(),
                target: name,
                ..GroundCommand::default()
            })
        }
        "controller" => {
            let [word] = args else {
                return Err(arity("controller", "RWA|RCS", args));
            };
            let c = controller(word)?;
            Ok(GroundCommand {
                op: GroundOp::SetController.code(),
                controller: c.code(),
                ..GroundCommand::default()
            })
        }
        "ellipsoid" => parse_ellipsoid(args),
        "param" => parse_param(args),
        _ => Err(format!(
            "unknown command `{verb}`{}; expected one of {}",
            did_you_mean(&verb.to_ascii_lowercase(), VERBS),
            VERBS.join(", ")
        )),
    }
}

/// Parse one command from a line of text: words split at white space, double quotes group a word.
pub fn parse_ground_str(text: &str) -> Result<GroundCommand, String> {
    let words = split_words(text)?;
    let refs: Vec<&str> = words.iter().map(String::as_str).collect();
    parse_ground(&refs)
}

/// Split at white space outside double quotes; the quotes are removed (`""` is an empty word).
pub fn split_words(text: &str) -> Result<Vec<String>, String> {
    let mut words = Vec::new();
    let mut cur = String::new();
    let mut started = false;
    let mut quoted = false;
    for ch in text.chars() {
        if ch == '"' {
            quoted = !quoted;
            started = true;
        } else if ch.is_whitespace() && !quoted {
            if started {
                words.push(std::mem::take(&mut cur));
                started = false;
            }
        } else {
            cur.push(ch);
            started = true;
        }
    }
    if quoted {
        return Err(format!("unterminated double quote in `{}`", text.trim()));
    }
    if started {
        words.push(cur);
    }
    Ok(words)
}

fn arity(verb: &str, usage: &str, args: &[&str]) -> String {
    match args {
        [] => format!("`{verb}` needs {usage}"),
        [_, extra, ..] => format!("`{verb}` takes {usage}; unexpected extra word `{extra}`"),
        [_] => format!("`{verb}` takes {usage}"),
    }
}

fn one_name(verb: &str, args: &[&str]) -> Result<Name, String> {
    match args {
        [word] => name_word(word),
        _ => Err(arity(verb, "one constraint name", args)),
    }
}

/// A constraint name given as a positional word.
fn name_word(word: &str) -> Result<Name, String> {
    if word.contains('=') {
        return Err(format!(
            "`{word}`: expected a constraint name here, not KEY=VALUE"
        ));
    }
    Name::new(word).map_err(|e| format!("`{word}`: {e}"))
}

fn name_value(word: &str, v: &str) -> Result<Name, String> {
    Name::new(v).map_err(|e| format!("`{word}`: {e}"))
}

fn number(word: &str, v: &str) -> Result<f64, String> {
    v.trim()
        .parse::<f64>()
        .ok()
        .filter(|_| !v.trim().is_empty())
        .ok_or_else(|| format!("`{word}`: `{v}` is not a number"))
}

fn triple(word: &str, v: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = v.split(',').collect();
    let [a, b, c] = parts.as_slice() else {
        return Err(format!(
            "`{word}`: expected three comma-separated numbers a,b,c, got {}",
            parts.len()
        ));
    };
    Ok([number(word, a)?, number(word, b)?, number(word, c)?])
}

fn boolean(word: &str, v: &str) -> Result<bool, String> {
    match v.to_ascii_lowercase().as_str() {
        "true" => Ok(true),
        "false" => Ok(false),
        _ => Err(format!("`{word}`: `{v}` is not true or false")),
    }
}

fn ctype(word: &str, v: &str) -> Result<ConstraintType, String> {
    ConstraintType::parse(&v.to_ascii_uppercase()).ok_or_else(|| {
        format!(
            "`{word}`: unknown constraint type `{v}`; accepted: {}",
            ConstraintType::names()
        )
    })
}

fn drop_keep(word: &str, v: &str) -> Result<DropKeep, String> {
    DropKeep::parse(&v.to_ascii_uppercase()).ok_or_else(|| {
        format!(
            "`{word}`: unknown drop/keep `{v}`; accepted: {}",
            DropKeep::names()
        )
    })
}

fn controller(word: &str) -> Result<Controller, String> {
    Controller::parse(&word.to_ascii_uppercase()).ok_or_else(|| {
        format!(
            "`{word}`: unknown controller; accepted: {}",
            Controller::names()
        )
    })
}

/// Split `KEY=VALUE`, check the key against `allowed` and against the keys already seen.
fn key_value<'w>(
    word: &'w str,
    allowed: &[&str],
    seen: &mut Vec<String>,
) -> Result<(&'w str, &'w str), String> {
    let Some((k, v)) = word.split_once('=') else {
        return Err(format!(
            "`{word}`: expected KEY=VALUE with KEY one of {}",
            allowed.join(", ")
        ));
    };
    if !allowed.contains(&k) {
        return Err(format!(
            "`{word}`: unknown key `{k}`{}; accepted: {}",
            did_you_mean(k, allowed),
            allowed.join(", ")
        ));
    }
    if seen.iter().any(|s| s == k) {
        return Err(format!("`{word}`: key `{k}` given twice"));
    }
    seen.push(k.to_string());
    Ok((k, v))
}

/// The attribute keys of a constraint command applied onto `e`; returns the mask of keys given.
fn entry_fields(words: &[&str], allowed: &[&str], e: &mut ConstraintEntry) -> Result<u32, String> {
    let mut seen = Vec::new();
    let mut mask = 0;
    for word in words {
        let (k, v) = key_value(word, allowed, &mut seen)?;
        let bit = ENTRY_KEYS
            .iter()
            .find(|(n, _)| *n == k)
            .map_or(0, |(_, b)| *b);
        match k {
            "name" => e.name = name_value(word, v)?,
            "celestial" => e.celestial = name_value(word, v)?,
            "body" => e.body = name_value(word, v)?,
            "half_angle_deg" => e.half_angle = deg_to_rad(number(word, v)?),
            "max_time_s" => e.max_time = number(word, v)?,
            "decay_rate" => e.decay_rate = number(word, v)?,
            "type" => e.ctype = ctype(word, v)?.code(),
            "drop_keep" => e.drop_keep = drop_keep(word, v)?.code(),
            "sun" => e.sun = boolean(word, v)? as u32,
            _ => {}
        }
        mask |= bit;
    }
    Ok(mask)
}

fn parse_add(args: &[&str]) -> Result<GroundCommand, String> {
    let Some((name, rest)) = args.split_first() else {
        return Err("`add` needs a constraint name and celestial=, body=, half_angle_deg=".into());
    };
    let mut e = ConstraintEntry {
        name: name_word(name)?,
        ..ConstraintEntry::default()
    };
    let allowed: Vec<&str> = ENTRY_KEYS.iter().skip(1).map(|(k, _)| *k).collect();
    let mask = entry_fields(rest, &allowed, &mut e)?;
    for (key, bit) in [
        ("celestial", modify::CELESTIAL),
        ("body", modify::BODY),
        ("half_angle_deg", modify::HALF_ANGLE),
    ] {
        if mask & bit == 0 {
            return Err(format!("`add {name}`: missing required key `{key}=`"));
        }
    }
    if mask & modify::SUN == 0 {
        e.sun = (e.celestial.as_str() == "SUN") as u32;
    }
    Ok(GroundCommand {
        op: GroundOp::AddConstraint.code(),
        target: e.name,
        entry: e,
        ..GroundCommand::default()
    })
}

fn parse_modify(args: &[&str]) -> Result<GroundCommand, String> {
    let Some((name, rest)) = args.split_first() else {
        return Err("`modify` needs a constraint name and at least one KEY=VALUE".into());
    };
    let target = name_word(name)?;
    let mut e = ConstraintEntry::default();
    let allowed: Vec<&str> = ENTRY_KEYS.iter().map(|(k, _)| *k).collect();
    let mask = entry_fields(rest, &allowed, &mut e)?;
    if mask == 0 {
        return Err(format!(
            "`modify {name}`: give at least one of {}",
            allowed.join(", ")
        ));
    }
    Ok(GroundCommand {
        op: GroundOp::ModifyConstraint.code(),
        mask,
        target,
        entry: e,
        ..GroundCommand::default()
    })
}

fn parse_ellipsoid(args: &[&str]) -> Result<GroundCommand, String> {
    let Some((set, rest)) = args.split_first() else {
        return Err("`ellipsoid` needs RWA|RCS rate_deg_s=a,b,c accel_deg_s2=a,b,c".into());
    };
    let c = controller(set)?;
    let allowed = ["rate_deg_s", "accel_deg_s2"];
    let mut seen = Vec::new();
    let mut el = Ellipsoids::default();
    for word in rest {
        let (k, v) = key_value(word, &allowed, &mut seen)?;
        let xs = triple(word, v)?.map(deg_to_rad);
        if k == "rate_deg_s" {
            el.rate = xs;
        } else {
            el.accel = xs;
        }
    }
    for k in allowed {
        if !seen.iter().any(|s| s == k) {
            return Err(format!("`ellipsoid {set}`: missing required key `{k}=`"));
        }
    }
    Ok(GroundCommand {
        op: GroundOp::SetEllipsoid.code(),
        controller: c.code(),
        ellipsoids: el,
        ..GroundCommand::default()
    })
}

fn parse_param(args: &[&str]) -> Result<GroundCommand, String> {
    let names: Vec<&str> = ParamId::ALL.iter().map(|p| p.as_str()).collect();
    let [word] = args else {
        return Err(arity("param", "one KEY=VALUE", args));
    };
    let (k, v) = key_value(word, &names, &mut Vec::new())?;
    let id = ParamId::parse(k).ok_or_else(|| format!("`{word}`: unknown parameter `{k}`"))?;
    Ok(GroundCommand {
        op: GroundOp::SetParam.code(),
        param: id.code(),
        value: param_to_si(id, number(word, v)?),
        ..GroundCommand::default()
    })
}

/// `" (did you mean `x`?)"` when `word` is close to one of `known`, else `""`.
pub fn did_you_mean(word: &str, known: &[&str]) -> String {
    closest(word, known)
        .map(|k| format!(" (did you mean `{k}`?)"))
        .unwrap_or_default()
}

/// The known word closest to `word`, when it is close enough to be a likely misspelling.
pub fn closest<'k>(word: &str, known: &[&'k str]) -> Option<&'k str> {
    let w = word.to_lowercase();
    known
        .iter()
        .map(|k| (levenshtein(&w, &k.to_lowercase()), *k))
        .filter(|(d, k)| *d <= (k.chars().count() / 3).max(1))
        .min_by_key(|(d, _)| *d)
        .map(|(_, k)| k)
}

fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = Vec::with_capacity(b.len() + 1);
        cur.push(i + 1);
        for (j, cb) in b.iter().enumerate() {
            let sub = prev.get(j).copied().unwrap_or(0) + usize::from(ca != *cb);
            let del = prev.get(j + 1).copied().unwrap_or(0) + 1;
            let ins = cur.last().copied().unwrap_or(0) + 1;
            cur.push(sub.min(del).min(ins));
        }
        prev = cur;
    }
    prev.last().copied().unwrap_or(0)
}

// ---------------------------------------------------------------------------------------------------
// describe

fn next_toward(x: f64, up: bool) -> f64 {
    // next representable double above (up) or below x; x finite
    if x == 0.0 {
        let tiny = f64::from_bits(1);
        return if up { tiny } else { -tiny };
    }
    let bits = x.to_bits();
    let away = (x > 0.0) == up;
    f64::from_bits(if away { bits + 1 } else { bits - 1 })
}

/// The file-unit value to print for SI value `si`: the shortest decimal `d` with `to_si(d) == si`, when
/// one exists near `from_si(si)` (always, for values that came from text through `to_si`).
fn file_value(si: f64, from_si: impl Fn(f64) -> f64, to_si: impl Fn(f64) -> f64) -> f64 {
    let d0 = from_si(si);
    if !d0.is_finite() || !si.is_finite() {
        return d0;
    }
    let mut candidates = vec![d0];
    let (mut up, mut down) = (d0, d0);
    for _ in 0..8 {
        up = next_toward(up, true);
        down = next_toward(down, false);
        candidates.push(up);
        candidates.push(down);
    }
    let exact: Vec<f64> = candidates.into_iter().filter(|d| to_si(*d) == si).collect();
    if exact.is_empty() {
        return d0;
    }
    // shortest decimal among the exact preimages
    for digits in 1..=17 {
        for d in &exact {
            if let Ok(r) = format!("{:.*e}", digits - 1, d).parse::<f64>() {
                if to_si(r) == si {
                    return r;
                }
            }
        }
    }
    exact.first().copied().unwrap_or(d0)
}

fn num(x: f64) -> String {
    format!("{x:?}")
}

fn deg(si: f64) -> String {
    num(file_value(si, f64::to_degrees, deg_to_rad))
}

fn quoted(n: &Name) -> String {
    let s = n.as_str();
    if s.is_empty() || s.contains(char::is_whitespace) {
        format!("\"{s}\"")
    } else {
        s.to_string()
    }
}

fn code_str<T: Copy>(
    code: u32,
    f: impl Fn(u32) -> Option<T>,
    s: impl Fn(T) -> &'static str,
) -> String {
    f(code).map_or_else(|| format!("INVALID({code})"), |t| s(t).to_string())
}

fn entry_field(key: &str, e: &ConstraintEntry) -> String {
    let v = match key {
        "name" => quoted(&e.name),
        "celestial" => quoted(&e.celestial),
        "body" => quoted(&e.body),
        "half_angle_deg" => deg(e.half_angle),
        "max_time_s" => num(e.max_time),
        "decay_rate" => num(e.decay_rate),
        "type" => code_str(
            e.ctype,
            |c| ConstraintType::try_from(c).ok(),
            ConstraintType::as_str,
        ),
        "drop_keep" => code_str(
            e.drop_keep,
            |c| DropKeep::try_from(c).ok(),
            DropKeep::as_str,
        ),
        "sun" => (e.sun != 0).to_string(),
        _ => String::new(),
    };
    format!("{key}={v}")
}

fn triple_deg(xs: &[f64; 3]) -> String {
    xs.iter().map(|x| deg(*x)).collect::<Vec<_>>().join(",")
}

/// A command in the text syntax of this module (file units).
pub fn describe(cmd: &GroundCommand) -> String {
    let ctrl = || {
        code_str(
            cmd.controller,
            |c| Controller::try_from(c).ok(),
            Controller::as_str,
        )
    };
    match GroundOp::try_from(cmd.op) {
        Ok(GroundOp::AddConstraint) => {
            let mut s = format!("add {}", quoted(&cmd.entry.name));
            for (k, _) in ENTRY_KEYS.iter().skip(1) {
                s.push(' ');
                s.push_str(&entry_field(k, &cmd.entry));
            }
            s
        }
        Ok(GroundOp::ModifyConstraint) => {
            let mut s = format!("modify {}", quoted(&cmd.target));
            for (k, bit) in ENTRY_KEYS {
                if cmd.mask & bit != 0 {
                    s.push(' ');
                    s.push_str(&entry_field(k, &cmd.entry));
                }
            }
            s
        }
        Ok(GroundOp::RemoveConstraint) => format!("remove {}", quoted(&cmd.target)),
        Ok(GroundOp::SetController) => format!("controller {}", ctrl()),
        Ok(GroundOp::SetEllipsoid) => format!(
            "ellipsoid {} rate_deg_s={} accel_deg_s2={}",
            ctrl(),
            triple_deg(&cmd.ellipsoids.rate),
            triple_deg(&cmd.ellipsoids.accel)
        ),
        Ok(GroundOp::SetParam) => match ParamId::try_from(cmd.param) {
            Ok(id) => {
                let v = if id.as_str().ends_with("_mrad") {
                    file_value(cmd.value, |r| r * 1000.0, mrad_to_rad)
                } else {
                    cmd.value
                };
                format!("param {}={}", id.as_str(), num(v))
            }
            Err(_) => format!("param INVALID({})={}", cmd.param, num(cmd.value)),
        },
        Err(_) => format!("INVALID(op {})", cmd.op),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suggestions() {
        assert_eq!(
            closest("half_angle", &["half_angle_deg", "body"]),
            Some("half_angle_deg")
        );
        assert_eq!(closest("celestial", &["C1", "B1"]), None);
        assert_eq!(
            closest("halfangle_deg", &["half_angle_deg", "body"]),
            Some("half_angle_deg")
        );
        assert_eq!(closest("modfy", VERBS), Some("modify"));
        assert_eq!(closest("xyz", VERBS), None);
    }

    #[test]
    fn thirty_degrees_prints_as_thirty() {
        assert_eq!(deg(deg_to_rad(30.0)), "30.0");
        assert_eq!(deg(deg_to_rad(0.2)), "0.2");
    }
}
