//! The layout rules of the README's "What is where", checked on the source
//! (issue 15): the modules of `services` depend on each other without a
//! cycle, the thesis math (`flight_core`) keeps to its math dependencies, the
//! stage processes stay the runner plus their stage, and no source file or
//! function grows past the sizes the README allows.
//!
//! Sizes are counted on the code outside `#[cfg(test)]` modules and test
//! files, with comments and string literals blanked (so a brace in a string
//! or a doc comment does not count).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const MAX_FILE_LINES: usize = 800;
const MAX_FN_LINES: usize = 150;
const MAX_STAGE_PROCESS_LINES: usize = 100;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The source folders of the workspace's crates (not tests, examples, fuzz).
fn source_files() -> Vec<PathBuf> {
    let r = repo();
    let mut files = vec![];
    for dir in [
        "ipc_types/src",
        "services/core/src",
        "services/link/src",
        "services/sim/src",
        "services/settings/src",
        "services/runtime/src",
        "services/stages/src",
        "services/src",
        "bench/src",
    ] {
        rust_files(&r.join(dir), &mut files);
    }
    files.retain(|p| {
        let name = p.file_name().unwrap().to_string_lossy();
        name != "tests.rs" && !name.ends_with("_tests.rs")
    });
    files.sort();
    files
}

/// The source with comments and the contents of string and char literals
/// replaced by spaces (newlines kept), so braces can be counted per line.
fn code_only(src: &str) -> String {
    let c: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let blank = |ch: char| if ch == '\n' { '\n' } else { ' ' };
    let ident = |ch: char| ch.is_alphanumeric() || ch == '_';
    let mut i = 0;
    while i < c.len() {
        let prev_ident = i > 0 && ident(c[i - 1]);
        if c[i] == '/' && c.get(i + 1) == Some(&'/') {
            while i < c.len() && c[i] != '\n' {
                out.push(' ');
                i += 1;
            }
        } else if c[i] == '/' && c.get(i + 1) == Some(&'*') {
            let mut depth = 0;
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    out.push(blank(c[i]));
                    i += 1;
                }
            }
        } else if c[i] == 'r' && !prev_ident && matches!(c.get(i + 1), Some('"') | Some('#')) {
            // raw string r"…", r#"…"#
            let mut j = i + 1;
            let mut hashes = 0;
            while c.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if c.get(j) != Some(&'"') {
                out.push(c[i]);
                i += 1;
                continue;
            }
            out.push_str(&" ".repeat(j - i + 1));
            i = j + 1;
            while i < c.len() {
                if c[i] == '"' && (0..hashes).all(|k| c.get(i + 1 + k) == Some(&'#')) {
                    out.push_str(&" ".repeat(hashes + 1));
                    i += hashes + 1;
                    break;
                }
                out.push(blank(c[i]));
                i += 1;
            }
        } else if c[i] == '"' {
            out.push(' ');
            i += 1;
            while i < c.len() && c[i] != '"' {
                if c[i] == '\\' {
                    out.push(' ');
                    i += 1;
                }
                if i < c.len() {
                    out.push(blank(c[i]));
                    i += 1;
                }
            }
            out.push(' ');
            i += 1;
        } else if c[i] == '\'' {
            // a char literal ('x', '\n', '\u{…}'); otherwise a lifetime
            let end = if c.get(i + 1) == Some(&'\\') {
                (i + 2..c.len().min(i + 12)).find(|&k| c[k] == '\'')
            } else if c.get(i + 2) == Some(&'\'') {
                Some(i + 2)
            } else {
                None
            };
            match end {
                Some(e) => {
                    out.push_str(&" ".repeat(e - i + 1));
                    i = e + 1;
                }
                None => {
                    out.push(c[i]);
                    i += 1;
                }
            }
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

/// The lines of a file before its first `#[cfg(test)]` item.
fn non_test_lines(src: &str) -> Vec<&str> {
    src.lines()
        .take_while(|l| l.trim() != "#[cfg(test)]")
        .collect()
}

/// Every function with a body: (name, first line, length in lines).
fn functions(code: &[&str]) -> Vec<(String, usize, usize)> {
    let mut found = vec![];
    for (start, line) in code.iter().enumerate() {
        let words: Vec<&str> = line.split_whitespace().collect();
        let Some(k) = words.iter().position(|w| *w == "fn") else {
            continue;
        };
        let qualifiers = [
            "pub",
            "pub(crate)",
            "pub(super)",
            "const",
            "async",
            "unsafe",
        ];
        if !words[..k]
            .iter()
            .all(|w| qualifiers.contains(w) || w.starts_with("extern"))
        {
            continue;
        }
        let name: String = words
            .get(k + 1)
            .map(|w| {
                w.chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect()
            })
            .unwrap_or_default();
        // `{}` depth of the body; `()`/`[]` depth of the signature, where a
        // `;` is part of a type (`[f64; 3]`), not the end of a declaration
        let (mut depth, mut nest) = (0i32, 0i32);
        let mut opened = false;
        'lines: for (j, l) in code.iter().enumerate().skip(start) {
            for ch in l.chars() {
                match ch {
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' => depth -= 1,
                    '(' | '[' if !opened => nest += 1,
                    ')' | ']' if !opened => nest -= 1,
                    ';' if !opened && nest == 0 => break 'lines,
                    _ => {}
                }
            }
            if opened && depth <= 0 {
                found.push((name.clone(), start + 1, j - start + 1));
                break;
            }
        }
    }
    found
}

fn rel(p: &Path) -> String {
    p.strip_prefix(repo()).unwrap_or(p).display().to_string()
}

#[test]
fn the_size_checker_sees_through_strings_and_comments() {
    let src = "fn a() {\n    let s = \"}}}\"; // }\n    let c = '}';\n    let r = r#\"{\"#;\n}\nfn b<'x>(v: &'x str) -> &'x str {\n    v\n}\nfn d(&self) -> u8;\nfn e(v: [f64; 3]) -> [f32; 3] {\n    v.map(|x| x as f32)\n}\n";
    let code = code_only(src);
    let lines: Vec<&str> = code.lines().collect();
    assert_eq!(
        functions(&lines),
        vec![
            ("a".to_string(), 1, 5),
            ("b".to_string(), 6, 3),
            ("e".to_string(), 10, 3)
        ]
    );
}

#[test]
fn no_source_file_or_function_is_over_the_readme_sizes() {
    let mut problems = vec![];
    for p in source_files() {
        let src = std::fs::read_to_string(&p).unwrap();
        let lines = non_test_lines(&src);
        if lines.len() > MAX_FILE_LINES {
            problems.push(format!(
                "{}: {} lines outside tests (over {MAX_FILE_LINES})",
                rel(&p),
                lines.len()
            ));
        }
        let code = code_only(&lines.join("\n"));
        let code: Vec<&str> = code.lines().collect();
        for (name, line, n) in functions(&code) {
            if n > MAX_FN_LINES {
                problems.push(format!(
                    "{}:{line}: fn {name} is {n} lines (over {MAX_FN_LINES})",
                    rel(&p)
                ));
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn each_stage_process_is_the_runner_plus_its_stage() {
    let r = repo().join("services/src/process");
    for f in [
        "estimator.rs",
        "controller.rs",
        "actuator/mod.rs",
        "ingest/mod.rs",
    ] {
        let src = std::fs::read_to_string(r.join(f)).unwrap();
        let n = src.lines().count();
        assert!(
            n <= MAX_STAGE_PROCESS_LINES,
            "process/{f}: {n} lines (over {MAX_STAGE_PROCESS_LINES})"
        );
        assert!(
            src.contains("runner::run_stage::<") || src.contains("runner::run_source::<"),
            "process/{f} does not run on the stage runner"
        );
    }
}

/// The top-level modules of `services/src` and the ones each names through
/// `crate::` outside its tests.
fn services_module_graph() -> BTreeMap<String, BTreeSet<String>> {
    let root = repo().join("services/src");
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut files = vec![];
    rust_files(&root, &mut files);
    for p in files {
        let relp = p.strip_prefix(&root).unwrap();
        let top = relp
            .iter()
            .next()
            .unwrap()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if top == "bin" || top == "lib" {
            continue;
        }
        let src = std::fs::read_to_string(&p).unwrap();
        let code = code_only(&non_test_lines(&src).join("\n"));
        let deps = graph.entry(top.clone()).or_default();
        let mut rest = code.as_str();
        while let Some(i) = rest.find("crate::") {
            rest = &rest[i + "crate::".len()..];
            let name: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() && name != top {
                deps.insert(name);
            }
        }
    }
    // keep only edges between the crate's own modules (not re-exported crates)
    let own: BTreeSet<String> = graph.keys().cloned().collect();
    for deps in graph.values_mut() {
        deps.retain(|d| own.contains(d));
    }
    graph
}

#[test]
fn the_modules_of_services_depend_on_each_other_without_a_cycle() {
    let graph = services_module_graph();
    assert!(graph.contains_key("process") && graph.contains_key("cli"));
    // depth-first search for a back edge
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| p == m) {
            let mut cycle = path[i..].to_vec();
            cycle.push(m.to_string());
            return Some(cycle);
        }
        if done.contains(m) {
            return None;
        }
        path.push(m.to_string());
        for d in graph.get(m).into_iter().flatten() {
            if let Some(c) = visit(d, graph, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(m.to_string());
        None
    }
    let mut done = BTreeSet::new();
    for m in graph.keys() {
        if let Some(cycle) = visit(m, &graph, &mut vec![], &mut done) {
            panic!(
                "module cycle in services: {} (graph: {graph:?})",
                cycle.join(" → ")
            );
        }
    }
    // the command line is on top: nothing below it reaches back into it
    for (m, deps) in &graph {
        assert!(
            m == "cli" || !deps.contains("cli"),
            "{m} depends on cli ({deps:?})"
        );
    }
}

#[test]
fn the_thesis_math_keeps_to_its_math_dependencies() {
    let text = std::fs::read_to_string(repo().join("services/core/Cargo.toml")).unwrap();
    let manifest: toml::Table = text.parse().unwrap();
    let deps: BTreeSet<&str> = manifest["dependencies"]
        .as_table()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    let allowed: BTreeSet<&str> = ["nalgebra", "rustfft", "thiserror", "serde"].into();
    assert!(
        deps.is_subset(&allowed),
        "flight_core depends on {:?}",
        deps.difference(&allowed).collect::<Vec<_>>()
    );
    // serde only behind the `serde` feature
    if let Some(serde) = manifest["dependencies"].get("serde") {
        assert_eq!(serde.get("optional").and_then(|v| v.as_bool()), Some(true));
    }
}
