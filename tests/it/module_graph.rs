//! No top-level module of the library imports another in a circle.
//!
//! The graph is read from the sources: an edge `a → b` for every `crate::b`
//! path in code (comments stripped) of a file under `src/a`. `lib.rs` and the
//! binary sit above everything and are not nodes.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::Path;

/// Top-level module → (imported module → one file that imports it).
type Graph = BTreeMap<String, BTreeMap<String, String>>;

fn strip_comments(source: &str) -> String {
    source
        .lines()
        .map(|line| match line.find("//") {
            Some(i) => &line[..i],
            None => line,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The first path segment of every item in `crate::{...}` groups and of every
/// `crate::x` path.
fn imported_modules(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let after = &rest[i + "crate::".len()..];
        if let Some(group) = after.strip_prefix('{') {
            let mut depth = 0usize;
            let mut item_start = true;
            let mut end = group.len();
            for (k, ch) in group.char_indices() {
                match ch {
                    '{' => depth += 1,
                    '}' if depth == 0 => {
                        end = k;
                        break;
                    }
                    '}' => depth -= 1,
                    ',' if depth == 0 => item_start = true,
                    c if item_start && (c.is_alphanumeric() || c == '_') => {
                        let name: String = group[k..]
                            .chars()
                            .take_while(|c| c.is_alphanumeric() || *c == '_')
                            .collect();
                        out.insert(name);
                        item_start = false;
                    }
                    _ => {}
                }
            }
            rest = &group[end.min(group.len())..];
        } else {
            let name: String = after
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            out.insert(name);
            rest = after;
        }
    }
    out
}

fn collect(dir: &Path, top: &str, modules: &BTreeSet<String>, graph: &mut Graph) {
    for entry in fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            collect(&path, top, modules, graph);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let code = strip_comments(&fs::read_to_string(&path).unwrap());
            for target in imported_modules(&code) {
                if target != top && modules.contains(&target) {
                    graph
                        .entry(top.to_string())
                        .or_default()
                        .entry(target)
                        .or_insert_with(|| path.display().to_string());
                }
            }
        }
    }
}

fn module_graph(src: &Path) -> Graph {
    let mut modules = BTreeSet::new();
    for entry in fs::read_dir(src).unwrap() {
        let path = entry.unwrap().path();
        let stem = path.file_stem().unwrap().to_string_lossy().to_string();
        if path.is_dir() || (stem != "lib" && stem != "main") {
            modules.insert(stem);
        }
    }
    let mut graph = Graph::new();
    for top in &modules {
        let dir = src.join(top);
        if dir.is_dir() {
            collect(&dir, top, &modules, &mut graph);
        } else {
            let code = strip_comments(&fs::read_to_string(src.join(format!("{top}.rs"))).unwrap());
            for target in imported_modules(&code) {
                if &target != top && modules.contains(&target) {
                    graph
                        .entry(top.clone())
                        .or_default()
                        .insert(target, format!("src/{top}.rs"));
                }
            }
        }
    }
    graph
}

/// One circle, as `a → b → … → a`, if there is any.
fn find_cycle(graph: &Graph) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        graph: &Graph,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(node.to_string(), 1);
        stack.push(node.to_string());
        for next in graph.get(node).into_iter().flat_map(|m| m.keys()) {
            match state.get(next.as_str()) {
                Some(1) => {
                    let from = stack.iter().position(|n| n == next).unwrap();
                    let mut cycle = stack[from..].to_vec();
                    cycle.push(next.clone());
                    return Some(cycle);
                }
                Some(_) => {}
                None => {
                    if let Some(c) = visit(next, graph, state, stack) {
                        return Some(c);
                    }
                }
            }
        }
        stack.pop();
        state.insert(node.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for node in graph.keys() {
        if !state.contains_key(node) {
            if let Some(c) = visit(node, graph, &mut state, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn no_module_imports_another_in_a_circle() {
    let graph = module_graph(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    assert!(graph.contains_key("aggregation"), "the graph was not read");
    if let Some(cycle) = find_cycle(&graph) {
        let witnesses: Vec<String> = cycle
            .windows(2)
            .map(|w| format!("{} → {} (in {})", w[0], w[1], graph[&w[0]][&w[1]]))
            .collect();
        panic!(
            "module circle {}:\n{}",
            cycle.join(" → "),
            witnesses.join("\n")
        );
    }
}

#[test]
fn the_checker_sees_a_planted_circle() {
    let code = "use crate::{env::Observation, Error};\nfn f() { crate::policy::x(); }";
    let found = imported_modules(code);
    assert!(found.contains("env") && found.contains("policy") && found.contains("Error"));
    let mut graph = Graph::new();
    graph
        .entry("a".into())
        .or_default()
        .insert("b".into(), "x".into());
    graph
        .entry("b".into())
        .or_default()
        .insert("c".into(), "y".into());
    assert_eq!(find_cycle(&graph), None);
    graph
        .entry("c".into())
        .or_default()
        .insert("a".into(), "z".into());
    assert_eq!(
        find_cycle(&graph).unwrap(),
        vec!["a".to_string(), "b".into(), "c".into(), "a".into()]
    );
}
