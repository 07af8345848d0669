//! The layout rules of the README's "What is where", checked on the source
//! (issues 15, 31): no two files of a crate depend on each other in a
//! circle, no crate holds more than a quarter of the Rust lines, the thesis math (`flight_core`) keeps to its math dependencies, the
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
    let mut files = vec![];
    for member in members() {
        rust_files(&member.join("src"), &mut files);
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
    let r = repo().join("services/processes/src");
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

/// The workspace's member folders, from the root manifest.
fn members() -> Vec<PathBuf> {
    let text = std::fs::read_to_string(repo().join("Cargo.toml")).unwrap();
    let manifest: toml::Table = text.parse().unwrap();
    manifest["workspace"]["members"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| repo().join(m.as_str().unwrap()))
        .collect()
}

/// One crate root (a library or a binary) and the folder its modules are in.
struct CrateRoot {
    file: PathBuf,
    dir: PathBuf,
}

/// The crate roots of one member: `src/lib.rs`, `src/main.rs`,
/// `src/bin/*.rs`, `src/bin/*/main.rs`.
fn crate_roots(member: &Path) -> Vec<CrateRoot> {
    let src = member.join("src");
    let mut roots = vec![];
    for f in ["lib.rs", "main.rs"] {
        if src.join(f).exists() {
            roots.push(CrateRoot {
                file: src.join(f),
                dir: src.clone(),
            });
        }
    }
    if let Ok(bins) = std::fs::read_dir(src.join("bin")) {
        for e in bins.flatten() {
            let p = e.path();
            if p.is_dir() && p.join("main.rs").exists() {
                roots.push(CrateRoot {
                    file: p.join("main.rs"),
                    dir: p,
                });
            } else if p.extension().is_some_and(|x| x == "rs") {
                roots.push(CrateRoot {
                    file: p.clone(),
                    dir: src.join("bin"),
                });
            }
        }
    }
    roots
}

/// A module path inside its crate (`[]` is the root).
type ModPath = Vec<String>;

/// The module files of one crate root (test files left out): path → file.
fn module_files(root: &CrateRoot) -> BTreeMap<ModPath, PathBuf> {
    let mut out = BTreeMap::new();
    out.insert(vec![], root.file.clone());
    fn walk(file: &Path, dir: &Path, at: &ModPath, out: &mut BTreeMap<ModPath, PathBuf>) {
        let src = std::fs::read_to_string(file).unwrap();
        let code = code_only(&non_test_lines(&src).join("\n"));
        for line in code.lines() {
            let l = line.trim();
            let l = l
                .strip_prefix("pub(crate) ")
                .or_else(|| l.strip_prefix("pub "))
                .unwrap_or(l);
            let Some(name) = l.strip_prefix("mod ").and_then(|r| r.strip_suffix(';')) else {
                continue;
            };
            let name = name.trim().to_string();
            let (f, sub) = if dir.join(format!("{name}.rs")).exists() {
                (dir.join(format!("{name}.rs")), dir.join(&name))
            } else if dir.join(&name).join("mod.rs").exists() {
                (dir.join(&name).join("mod.rs"), dir.join(&name))
            } else {
                continue;
            };
            if name == "tests" || name.ends_with("_tests") {
                continue;
            }
            let mut p = at.clone();
            p.push(name);
            out.insert(p.clone(), f.clone());
            walk(&f, &sub, &p, out);
        }
    }
    let dir = root.dir.clone();
    walk(&root.file, &dir, &vec![], &mut out);
    out
}

/// The paths a piece of code names after `prefix` (`crate::`, `super::`,
/// a child module's `name::`), with `{a, b::c}` groups spread out.
fn named_paths(code: &str, prefix: &str) -> Vec<Vec<String>> {
    fn ident(c: char) -> bool {
        c.is_alphanumeric() || c == '_'
    }
    fn path_at(chars: &[char], mut i: usize, base: Vec<String>, out: &mut Vec<Vec<String>>) {
        let mut p = base;
        loop {
            let start = i;
            while i < chars.len() && ident(chars[i]) {
                i += 1;
            }
            if i > start {
                p.push(chars[start..i].iter().collect());
            }
            if chars.get(i) == Some(&':') && chars.get(i + 1) == Some(&':') {
                i += 2;
                if chars.get(i) == Some(&'{') {
                    // a group: each comma-separated entry continues the path
                    i += 1;
                    let mut depth = 0;
                    let mut entry_start = i;
                    while i < chars.len() {
                        match chars[i] {
                            '{' => depth += 1,
                            '}' if depth == 0 => break,
                            '}' => depth -= 1,
                            ',' if depth == 0 => {
                                let e: String = chars[entry_start..i].iter().collect();
                                path_at(&e.trim().chars().collect::<Vec<_>>(), 0, p.clone(), out);
                                entry_start = i + 1;
                            }
                            _ => {}
                        }
                        i += 1;
                    }
                    let e: String = chars[entry_start..i.min(chars.len())].iter().collect();
                    path_at(&e.trim().chars().collect::<Vec<_>>(), 0, p.clone(), out);
                    return;
                }
                continue;
            }
            break;
        }
        out.push(p);
    }
    let chars: Vec<char> = code.chars().collect();
    let pre: Vec<char> = prefix.chars().collect();
    let mut out = vec![];
    let mut i = 0;
    while i + pre.len() <= chars.len() {
        let before_ok = i == 0 || !(ident(chars[i - 1]) || chars[i - 1] == ':');
        if before_ok && chars[i..i + pre.len()] == pre[..] {
            path_at(&chars, i + pre.len(), vec![], &mut out);
            i += pre.len();
        } else {
            i += 1;
        }
    }
    out
}

/// The module files of one crate and, for each, the module files it names
/// (outside its tests): through `crate::`, `super::` and its own children.
fn file_graph(root: &CrateRoot) -> BTreeMap<ModPath, BTreeSet<ModPath>> {
    let modules = module_files(root);
    // the longest module prefix of a path
    let resolve = |p: &[String]| -> ModPath {
        (0..=p.len())
            .rev()
            .map(|n| p[..n].to_vec())
            .find(|m| modules.contains_key(m))
            .unwrap_or_default()
    };
    let mut graph = BTreeMap::new();
    for (at, file) in &modules {
        let src = std::fs::read_to_string(file).unwrap();
        let code = code_only(&non_test_lines(&src).join("\n"));
        let mut deps = BTreeSet::new();
        for p in named_paths(&code, "crate::") {
            deps.insert(resolve(&p));
        }
        for p in named_paths(&code, "super::") {
            // `super::super::x`: each leading `super` goes up one module
            let ups = 1 + p.iter().take_while(|s| *s == "super").count();
            if ups <= at.len() {
                let mut full = at[..at.len() - ups].to_vec();
                full.extend(p.iter().skip(ups - 1).cloned());
                deps.insert(resolve(&full));
            }
        }
        for (child, _) in modules.range(at.clone()..) {
            if child.len() == at.len() + 1 && child.starts_with(at) {
                let name = child.last().unwrap();
                let direct = !named_paths(&code, &format!("{name}::")).is_empty();
                let by_self = named_paths(&code, "self::")
                    .iter()
                    .any(|p| p.first() == Some(name));
                if direct || by_self {
                    deps.insert(child.clone());
                }
            }
        }
        deps.remove(at);
        graph.insert(at.clone(), deps);
    }
    graph
}

/// The circles of a graph: each set of nodes that reach each other (its
/// strongly connected components of more than one node), smallest node first.
fn find_cycles<T: Ord + Clone>(graph: &BTreeMap<T, BTreeSet<T>>) -> Vec<Vec<T>> {
    let reach = |from: &T| -> BTreeSet<T> {
        let mut seen = BTreeSet::new();
        let mut todo: Vec<T> = graph.get(from).into_iter().flatten().cloned().collect();
        while let Some(n) = todo.pop() {
            if seen.insert(n.clone()) {
                todo.extend(graph.get(&n).into_iter().flatten().cloned());
            }
        }
        seen
    };
    let reached: BTreeMap<&T, BTreeSet<T>> = graph.keys().map(|k| (k, reach(k))).collect();
    let mut placed = BTreeSet::new();
    let mut out = vec![];
    for k in graph.keys() {
        if placed.contains(k) || !reached[k].contains(k) {
            continue;
        }
        let circle: Vec<T> = reached[k]
            .iter()
            .filter(|o| reached.get(o).is_some_and(|r| r.contains(k)))
            .cloned()
            .collect();
        placed.extend(circle.iter().cloned());
        out.push(circle);
    }
    out
}

#[test]
fn the_module_checker_sees_groups_parents_and_children() {
    let code = "use crate::a::{b::C, d};\nuse super::super::e;\nlet x = f::g();";
    assert_eq!(
        named_paths(code, "crate::"),
        vec![vec!["a", "b", "C"], vec!["a", "d"]]
    );
    assert_eq!(named_paths(code, "super::"), vec![vec!["super", "e"]]);
    assert_eq!(named_paths(code, "f::"), vec![vec!["g"]]);
    assert!(named_paths("xf::g()", "f::").is_empty());
    let graph: BTreeMap<u8, BTreeSet<u8>> =
        [(1, [2].into()), (2, [3].into()), (3, [1].into())].into();
    assert_eq!(find_cycles(&graph), vec![vec![1, 2, 3]]);
    let tree: BTreeMap<u8, BTreeSet<u8>> = [(1, [2, 3].into()), (2, [3].into())].into();
    assert!(find_cycles(&tree).is_empty());
}

#[test]
fn no_two_files_of_a_crate_depend_on_each_other_in_a_circle() {
    let mut cycles = vec![];
    let mut crates = 0;
    for member in members() {
        for root in crate_roots(&member) {
            crates += 1;
            let graph = file_graph(&root);
            let modules = module_files(&root);
            for c in find_cycles(&graph) {
                let files: Vec<String> = c.iter().map(|m| rel(&modules[m])).collect();
                cycles.push(files.join(" ↔ "));
            }
        }
    }
    assert!(crates > 10, "only {crates} crate roots found");
    assert!(cycles.is_empty(), "module cycles:\n{}", cycles.join("\n"));
}

#[test]
fn no_crate_holds_more_than_a_quarter_of_the_rust_lines() {
    let lines = |dir: &Path| -> usize {
        let mut files = vec![];
        rust_files(dir, &mut files);
        files
            .iter()
            .map(|f| std::fs::read_to_string(f).unwrap().lines().count())
            .sum()
    };
    let mut total = 0;
    for dir in ["ipc_types", "services", "bench", "tests", "fuzz"] {
        total += lines(&repo().join(dir));
    }
    let mut over = vec![];
    for member in members() {
        let n = lines(&member.join("src"));
        if n * 4 > total {
            over.push(format!("{}: {n} of {total} lines", rel(&member)));
        }
    }
    assert!(over.is_empty(), "over 25 %: {over:?}");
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
