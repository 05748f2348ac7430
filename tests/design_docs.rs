//! The per-component design descriptions (`services/*/docs/sdd*.md`, `src/testbed/docs/sdd*.md`) and
//! their requirements tables: each file has one, its IDs are unique, every test it names in its
//! `Verified by` column exists as a test function of the workspace, and docs/DESIGN.md links every file.
//!
//! A requirements table is the Markdown table whose header is `| ID | Requirement | Verified by |`. A
//! `Verified by` cell names tests in backticks (bare Rust function names; a file may follow in plain
//! parentheses) or is exactly `no test`.
//!
//! A test function is a `fn NAME(` with `#[test]` among the attribute and comment lines right above it
//! (a few at most), a `fn NAME(` inside a `proptest! { … }` block, or a name given to a `macro_rules!` macro whose body declares `#[test]`
//! functions (the leading identifier arguments of its invocations, as the `tiered!` generator tests of
//! services/cmt/tests/properties.rs are declared).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Lines above a `fn` within which its `#[test]` attribute is looked for (doc comments and other
/// attributes such as `#[ignore = "…"]` may come between, nothing else).
const ATTRIBUTE_REACH: usize = 6;

const TABLE_HEADER: [&str; 3] = ["ID", "Requirement", "Verified by"];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every `sdd*.md` of the component folders, as paths relative to the root, sorted.
fn sdd_files() -> Vec<PathBuf> {
    let mut dirs = vec![PathBuf::from("src/testbed/docs")];
    for e in std::fs::read_dir(root().join("services")).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            dirs.push(p.strip_prefix(root()).unwrap().join("docs"));
        }
    }
    let mut out = Vec::new();
    for d in dirs {
        let Ok(entries) = std::fs::read_dir(root().join(&d)) else {
            continue;
        };
        for e in entries {
            let name = e.unwrap().file_name().to_string_lossy().to_string();
            if name.starts_with("sdd") && name.ends_with(".md") {
                out.push(d.join(name));
            }
        }
    }
    out.sort();
    out
}

/// One row of a requirements table.
#[derive(Debug)]
struct Row {
    line: usize,
    id: String,
    requirement: String,
    verified_by: String,
}

/// The cells of a table line (`| a | b |` → `["a", "b"]`), if it is one.
fn cells(line: &str) -> Option<Vec<String>> {
    let t = line.trim();
    let inner = t.strip_prefix('|')?.strip_suffix('|')?;
    Some(inner.split('|').map(|c| c.trim().to_string()).collect())
}

/// The requirements table of a document: its rows, or why it has none. Any line of the table that is
/// not a row of three cells is an error.
fn requirements_table(text: &str) -> Result<Vec<Row>, String> {
    let lines: Vec<&str> = text.lines().collect();
    let header = lines
        .iter()
        .position(|l| cells(l).is_some_and(|c| c == TABLE_HEADER))
        .ok_or("no requirements table (header `| ID | Requirement | Verified by |`)")?;
    let separator = lines.get(header + 1).and_then(|l| cells(l));
    if !separator.is_some_and(|c| c.len() == 3 && c.iter().all(|x| x.starts_with("---"))) {
        return Err(format!(
            "line {}: the table header is not followed by `|---|---|---|`",
            header + 2
        ));
    }
    let mut rows = Vec::new();
    for (i, l) in lines.iter().enumerate().skip(header + 2) {
        if !l.trim_start().starts_with('|') {
            break;
        }
        match cells(l) {
            Some(c) if c.len() == 3 => rows.push(Row {
                line: i + 1,
                id: c[0].clone(),
                requirement: c[1].clone(),
                verified_by: c[2].clone(),
            }),
            _ => return Err(format!("line {}: not a row of three cells: {l}", i + 1)),
        }
    }
    if rows.is_empty() {
        return Err("the requirements table has no rows".into());
    }
    Ok(rows)
}

/// The spans in backticks of a cell.
fn backticked(cell: &str) -> Vec<String> {
    cell.split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect()
}

fn is_identifier(s: &str) -> bool {
    let mut chars = s.chars();
    chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// The name of the function a line declares (`fn NAME(` or `fn NAME<`), if it declares one.
fn declared_fn(line: &str) -> Option<String> {
    let t = line.trim_start();
    let t = t.strip_prefix("pub ").unwrap_or(t);
    let t = t.strip_prefix("async ").unwrap_or(t);
    let rest = t.strip_prefix("fn ")?;
    let end = rest.find(['(', '<'])?;
    let name = rest[..end].trim();
    is_identifier(name).then(|| name.to_string())
}

/// The text from `open` (an opening bracket at byte `at`) to its matching close, exclusive.
fn bracketed(text: &str, at: usize) -> &str {
    let bytes = text.as_bytes();
    let (open, close) = match bytes[at] {
        b'(' => (b'(', b')'),
        b'[' => (b'[', b']'),
        _ => (b'{', b'}'),
    };
    let mut depth = 0usize;
    for (i, &b) in bytes.iter().enumerate().skip(at) {
        if b == open {
            depth += 1;
        } else if b == close {
            depth -= 1;
            if depth == 0 {
                return &text[at + 1..i];
            }
        }
    }
    &text[at + 1..]
}

/// The test functions one Rust source declares (see the module docs).
fn test_functions(text: &str) -> BTreeSet<String> {
    let lines: Vec<&str> = text.lines().collect();
    let mut found = BTreeSet::new();
    // `#[test]` functions
    for (i, l) in lines.iter().enumerate() {
        if let Some(name) = declared_fn(l) {
            // up through the attributes and comments right above it
            let above = lines[i.saturating_sub(ATTRIBUTE_REACH)..i]
                .iter()
                .rev()
                .map(|a| a.trim())
                .take_while(|a| a.starts_with("#[") || a.starts_with("//"));
            if above.into_iter().any(|a| a == "#[test]") {
                found.insert(name);
            }
        }
    }
    // functions inside `proptest! { … }`
    for (at, _) in text.match_indices("proptest!") {
        let Some(open) = text[at..].find(['{', '(']).map(|o| at + o) else {
            continue;
        };
        found.extend(bracketed(text, open).lines().filter_map(declared_fn));
    }
    // names given to a macro that declares `#[test]` functions
    for (at, _) in text.match_indices("macro_rules!") {
        let rest = &text[at + "macro_rules!".len()..];
        let Some(name) = rest
            .split_whitespace()
            .next()
            .map(|n| n.trim_end_matches('{'))
        else {
            continue;
        };
        let Some(open) = rest.find('{').map(|o| at + "macro_rules!".len() + o) else {
            continue;
        };
        if !bracketed(text, open).contains("#[test]") {
            continue;
        }
        for (call, _) in text.match_indices(&format!("{name}!")) {
            let Some(open) = text[call..].find(['(', '{', '[']).map(|o| call + o) else {
                continue;
            };
            let args: String = bracketed(text, open)
                .lines()
                .filter(|l| !l.trim_start().starts_with("//") && !l.trim_start().starts_with("#["))
                .collect::<Vec<_>>()
                .join("\n");
            found.extend(
                args.split(',')
                    .map(str::trim)
                    .take_while(|a| is_identifier(a))
                    .map(str::to_string),
            );
        }
    }
    found
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Every test function of the workspace: in tests/, src/, ipc-types/src/ and each service crate's
/// src/ and tests/.
fn workspace_tests() -> BTreeSet<String> {
    let mut dirs = vec![
        root().join("tests"),
        root().join("src"),
        root().join("ipc-types/src"),
    ];
    for e in std::fs::read_dir(root().join("services")).unwrap() {
        let p = e.unwrap().path();
        dirs.push(p.join("src"));
        dirs.push(p.join("tests"));
    }
    let mut files = Vec::new();
    for d in &dirs {
        rust_files(d, &mut files);
    }
    files
        .iter()
        // this file's own example source declares names that are not tests
        .filter(|f| !f.ends_with("tests/design_docs.rs"))
        .flat_map(|f| test_functions(&std::fs::read_to_string(f).unwrap()))
        .collect()
}

/// Every sdd file with its rows (a file without a table fails here).
fn all_tables() -> Vec<(PathBuf, Vec<Row>)> {
    let files = sdd_files();
    assert!(!files.is_empty(), "no sdd*.md found");
    let mut out = Vec::new();
    let mut bad = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(root().join(&f)).unwrap();
        match requirements_table(&text) {
            Ok(rows) => out.push((f, rows)),
            Err(e) => bad.push(format!("{}: {e}", f.display())),
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
    out
}

#[test]
fn every_sdd_file_has_a_requirements_table_with_rows() {
    for (f, rows) in all_tables() {
        for r in rows {
            assert!(
                !r.requirement.is_empty() && !r.verified_by.is_empty(),
                "{}:{}: an empty cell",
                f.display(),
                r.line
            );
        }
    }
}

#[test]
fn requirement_ids_are_well_formed_and_never_repeat() {
    let mut seen: BTreeMap<String, String> = BTreeMap::new();
    let mut bad = Vec::new();
    for (f, rows) in all_tables() {
        for r in rows {
            let at = format!("{}:{}", f.display(), r.line);
            let well_formed = r.id.split_once('-').is_some_and(|(p, n)| {
                p.len() == 3
                    && p.chars().all(|c| c.is_ascii_uppercase())
                    && n.len() == 2
                    && n.chars().all(|c| c.is_ascii_digit())
            });
            if !well_formed {
                bad.push(format!("{at}: ID {:?} is not like ACM-01", r.id));
            }
            if let Some(first) = seen.insert(r.id.clone(), at.clone()) {
                bad.push(format!("{at}: ID {} repeats the one at {first}", r.id));
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn every_test_named_in_verified_by_is_a_test_function_of_the_workspace() {
    let tests = workspace_tests();
    let mut bad = Vec::new();
    for (f, rows) in all_tables() {
        for r in rows {
            let at = format!("{}:{} ({})", f.display(), r.line, r.id);
            let names = backticked(&r.verified_by);
            if names.is_empty() && r.verified_by != "no test" {
                bad.push(format!(
                    "{at}: names no test in backticks and is not `no test`"
                ));
            }
            for n in names {
                if !is_identifier(&n) {
                    bad.push(format!(
                        "{at}: `{n}` is not a function name (files go in plain parentheses)"
                    ));
                } else if !tests.contains(&n) {
                    bad.push(format!(
                        "{at}: `{n}` is not a test function of the workspace"
                    ));
                }
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn design_md_links_every_sdd_file_and_every_sdd_link_exists() {
    let design = std::fs::read_to_string(root().join("docs/DESIGN.md")).unwrap();
    let mut bad = Vec::new();
    for f in sdd_files() {
        let link = format!("](../{})", f.display());
        if !design.contains(&link) {
            bad.push(format!(
                "docs/DESIGN.md does not link {} (`{link}`)",
                f.display()
            ));
        }
    }
    for (at, _) in design.match_indices("](../") {
        let target = &design[at + 2..];
        let target = &target[..target.find(')').unwrap_or(target.len())];
        let target = target.split('#').next().unwrap();
        if target.contains("/sdd") && !root().join("docs").join(target).is_file() {
            bad.push(format!(
                "docs/DESIGN.md links {target}, which does not exist"
            ));
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// The finder itself: `#[test]` functions (with attributes and docs between), proptest functions and
/// macro-generated tests are found; helpers, and functions whose `#[test]` is too far above, are not.
#[test]
fn the_test_finder_tells_test_functions_from_other_functions() {
    let src = r#"
#[test]
fn plain() {}

/// Docs.
#[test]
#[ignore = "long"]
fn ignored_one() {}

fn helper() {}

proptest! {
    #![proptest_config(ProptestConfig::default())]
    fn generated(x in 0..3u8) { prop_assert!(x < 3); }
}

macro_rules! tiered {
    ($quick:ident, $full:ident, $n:expr) => {
        #[test]
        fn $quick() {}
        #[test]
        fn $full() {}
    };
}

tiered!(
    /// Doc.
    quick_tier,
    full_tier,
    700
);

#[test]
// one
// two
// three
// four
// five
// six
fn too_far() {}
"#;
    let found = test_functions(src);
    let want: BTreeSet<String> = [
        "plain",
        "ignored_one",
        "generated",
        "quick_tier",
        "full_tier",
    ]
    .map(String::from)
    .into();
    assert_eq!(found, want);
}
