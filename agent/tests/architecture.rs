//! The house stays a DAG: a module may use only modules below it in the pipeline's order, and
//! no crate of the workspace has an import cycle between its top-level modules.
//!
//! The check reads the sources: every `crate::…` path outside comments (in `use` lists too) is
//! an edge from the file's top-level module to the named one. Unit tests (`tests.rs` files and
//! `#[cfg(test)] mod tests`) are left out: they may reach up. Rust allows cycles between
//! modules of one crate, so nothing but this test keeps them out.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The agent's modules, bottom first. A module may use only modules listed before it.
///
/// `cluster` sits below `fusion` although clusters come after fusion in the data flow: it is the
/// clustering library (DBSCAN, the voxel hash) that the fusion stage's voxel maps run
/// incrementally. `config` is the agent's whole TOML document, the sum of the stages' own
/// configs, so it sits above every stage and below only the mission that reads it.
const AGENT_LAYERS: &[&str] = &[
    // Plain helpers every stage may use.
    "images",
    "codec",
    "ratelog",
    "notify",
    "doorbell",
    "clock",
    "memory",
    "control",
    // The pipeline, in the order data flows.
    "ingest",
    "status",
    "keyframe",
    "cluster",
    "fusion",
    "archive",
    "registration",
    "change",
    "vlm",
    "verdicts",
    "record",
    "logging",
    // The operator's side and the wiring.
    "client",
    "api",
    "config",
    "mission",
    "report",
];

/// Removes `//` comments (doc comments included) so that links in prose are not edges.
fn strip_comments(line: &str) -> &str {
    let bytes = line.as_bytes();
    let mut in_str = false;
    let mut i = 0;
    while i < bytes.len() {
        match bytes[i] {
            b'\\' if in_str => i += 1,
            b'"' => in_str = !in_str,
            b'/' if !in_str && bytes.get(i + 1) == Some(&b'/') => return &line[..i],
            _ => {}
        }
        i += 1;
    }
    line
}

/// The top-level modules named by `crate::` paths in `code`, `use crate::{a, b::c}` included.
fn referenced(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let ident =
        |s: &str| -> String { s.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect() };
    let mut rest = code;
    while let Some(at) = rest.find("crate::") {
        let before = rest[..at].chars().next_back();
        rest = &rest[at + "crate::".len()..];
        if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') {
            continue; // `$crate::` or an identifier ending in `crate`
        }
        if let Some(group) = rest.strip_prefix('{') {
            // A use list: the first segment of every top-level item.
            let mut depth = 0usize;
            let mut item_start = true;
            for (i, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => item_start = true,
                    c if item_start && (c.is_ascii_alphabetic() || c == '_') => {
                        out.insert(ident(&group[i..]));
                        item_start = false;
                    }
                    _ => {}
                }
            }
        } else {
            let name = ident(rest);
            if !name.is_empty() {
                out.insert(name);
            }
        }
    }
    out
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// Edges between the top-level modules of the library under `src` (binaries left out).
fn module_graph(src: &Path) -> BTreeMap<String, BTreeMap<String, Vec<String>>> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let mut graph: BTreeMap<String, BTreeMap<String, Vec<String>>> = BTreeMap::new();
    for file in files {
        let rel = file.strip_prefix(src).expect("under src");
        let first = rel.components().next().expect("a path").as_os_str().to_string_lossy().into_owned();
        let is_tests = rel.file_name().is_some_and(|n| n == "tests.rs");
        if first == "bin" || first == "main.rs" || first == "lib.rs" || is_tests {
            continue;
        }
        let module = first.trim_end_matches(".rs").to_owned();
        let text = std::fs::read_to_string(&file).expect("readable source");
        // Unit tests may reach up (a clock test opens a source through the driver): the house
        // is the code that ships, so a file's `#[cfg(test)] mod tests` is left out.
        let shipped = text.find("#[cfg(test)]\nmod tests").map_or(text.as_str(), |at| &text[..at]);
        let code: String = shipped.lines().map(strip_comments).collect::<Vec<_>>().join("\n");
        let edges = graph.entry(module.clone()).or_default();
        for target in referenced(&code) {
            // Items of the crate root (`crate::VERSION`) are below every module.
            if target != module && !target.starts_with(|c: char| c.is_ascii_uppercase()) {
                edges.entry(target).or_default().push(rel.display().to_string());
            }
        }
    }
    graph
}

/// Every cycle's modules (strongly connected components of more than one module).
fn cycles(graph: &BTreeMap<String, BTreeMap<String, Vec<String>>>) -> Vec<Vec<String>> {
    let names: Vec<&String> = graph.keys().collect();
    let reach = |from: &String| -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut stack = vec![from.clone()];
        while let Some(n) = stack.pop() {
            for next in graph.get(&n).into_iter().flat_map(|e| e.keys()) {
                if seen.insert(next.clone()) {
                    stack.push(next.clone());
                }
            }
        }
        seen
    };
    let reaches: BTreeMap<&String, BTreeSet<String>> = names.iter().map(|n| (*n, reach(n))).collect();
    let mut out: Vec<Vec<String>> = Vec::new();
    for n in &names {
        let mut scc: Vec<String> = names
            .iter()
            .filter(|m| reaches[*n].contains(**m) && reaches[**m].contains(*n))
            .map(|m| (*m).clone())
            .collect();
        scc.sort();
        if scc.len() > 1 && !out.contains(&scc) {
            out.push(scc);
        }
    }
    out
}

fn crate_src(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(name).join("src")
}

#[test]
fn agent_modules_use_only_modules_below_them() {
    let graph = module_graph(&crate_src("agent"));
    let rank = |m: &str| AGENT_LAYERS.iter().position(|l| *l == m);
    let mut wrong = Vec::new();
    for (module, edges) in &graph {
        let Some(from) = rank(module) else {
            wrong.push(format!("module `{module}` has no place in AGENT_LAYERS"));
            continue;
        };
        for (target, files) in edges {
            match rank(target) {
                Some(to) if to < from => {}
                Some(_) => {
                    wrong.push(format!("`{module}` uses `{target}` above it (in {})", files.join(", ")))
                }
                None => wrong.push(format!("`{module}` uses `{target}`, which has no place in AGENT_LAYERS")),
            }
        }
    }
    assert!(wrong.is_empty(), "the agent's layering is broken:\n{}", wrong.join("\n"));
}

#[test]
fn no_crate_has_an_import_cycle() {
    let mut found = Vec::new();
    for name in ["ipc_types", "sensors", "agent", "tests"] {
        for cycle in cycles(&module_graph(&crate_src(name))) {
            found.push(format!("{name}: {}", cycle.join(" ↔ ")));
        }
    }
    assert!(found.is_empty(), "import cycles:\n{}", found.join("\n"));
}

#[test]
fn the_checker_sees_use_lists_and_ignores_comments() {
    let code = "use crate::{alpha::X, beta, gamma::{a, b}};\nlet x = crate::delta::f(); // crate::epsilon\n";
    let code: String = code.lines().map(strip_comments).collect::<Vec<_>>().join("\n");
    let got: Vec<String> = referenced(&code).into_iter().collect();
    assert_eq!(got, ["alpha", "beta", "delta", "gamma"]);
    let mut g: BTreeMap<String, BTreeMap<String, Vec<String>>> = BTreeMap::new();
    g.entry("a".into()).or_default().insert("b".into(), vec![]);
    g.entry("b".into()).or_default().insert("a".into(), vec![]);
    g.entry("c".into()).or_default().insert("a".into(), vec![]);
    assert_eq!(cycles(&g), vec![vec!["a".to_owned(), "b".to_owned()]]);
}
