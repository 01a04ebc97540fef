//! The crates' module graphs have no import circles.
//!
//! Every `crate::`, `super::` and `self::` path in a crate's non-test code (in `use`
//! declarations, expanded through their braces, and inline) is an edge from the module
//! that writes it to the module it names (the longest prefix that is a module), and so is
//! a path through a child module's name. A module's own descendants are its parts, so
//! edges to them are left out; everything else must form no cycle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The workspace root (this crate lives in `tests/`).
fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ lives in the workspace")
        .to_path_buf()
}

/// Every `.rs` file under `src`, with its module path (`a::b`; the crate root is "").
fn modules(src: &Path) -> BTreeMap<String, PathBuf> {
    let mut out = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("source dir").flatten() {
            let path = entry.path();
            if path.is_dir() {
                if path.file_name().is_some_and(|n| n != "bin") {
                    stack.push(path);
                }
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = path.strip_prefix(src).expect("under src");
            let mut parts: Vec<String> = rel
                .iter()
                .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string())
                .collect();
            if matches!(
                parts.last().map(String::as_str),
                Some("mod" | "lib" | "main")
            ) {
                parts.pop();
            }
            out.insert(parts.join("::"), path);
        }
    }
    out
}

/// The source without comments, string literals and `#[cfg(test)] mod` blocks.
fn code_of(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '/' if chars.peek() == Some(&'/') => {
                for c in chars.by_ref() {
                    if c == '\n' {
                        out.push('\n');
                        break;
                    }
                }
            }
            '"' => {
                let mut escaped = false;
                for c in chars.by_ref() {
                    if escaped {
                        escaped = false;
                    } else if c == '\\' {
                        escaped = true;
                    } else if c == '"' {
                        break;
                    }
                }
                out.push_str("\"\"");
            }
            other => out.push(other),
        }
    }
    // Test modules sit at the end of their files.
    match out.find("#[cfg(test)]\nmod ") {
        Some(i) => out[..i].to_string(),
        None => out,
    }
}

/// Expands a `use` tree (`a::{b, c::{d, e}}`) into whole paths.
fn expand(tree: &str) -> Vec<String> {
    let tree = tree.trim();
    let Some(open) = tree.find('{') else {
        let path = tree.split(" as ").next().unwrap_or(tree).trim();
        return vec![path.to_string()];
    };
    let prefix = tree[..open].trim_end_matches("::").trim();
    let inner = &tree[open + 1..tree.rfind('}').expect("balanced braces")];
    let (mut depth, mut start, mut items) = (0, 0, Vec::new());
    for (i, c) in inner.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                items.push(&inner[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    items.push(&inner[start..]);
    items
        .into_iter()
        .filter(|i| !i.trim().is_empty())
        .flat_map(expand)
        .map(|p| match p.as_str() {
            "self" => prefix.to_string(),
            _ => format!("{prefix}::{p}"),
        })
        .collect()
}

fn is_ident_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

/// Every path the code refers to: `use` trees expanded, then inline paths.
fn paths(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = code.to_string();
    let mut from = 0;
    while let Some(i) = rest[from..].find("use ").map(|i| i + from) {
        if i > 0 && is_ident_byte(rest.as_bytes()[i - 1]) {
            from = i + 4;
            continue;
        }
        let end = i + rest[i..].find(';').expect("use ends with ;");
        out.extend(expand(&rest[i + 4..end]));
        rest.replace_range(i..=end, " ");
        from = i;
    }
    let bytes = rest.as_bytes();
    let mut i = 0;
    while i < bytes.len() {
        let is_start = i == 0 || !(bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_');
        if is_start && (bytes[i].is_ascii_alphabetic() || bytes[i] == b'_') {
            let mut j = i;
            while j < bytes.len()
                && (bytes[j].is_ascii_alphanumeric() || bytes[j] == b'_' || bytes[j] == b':')
            {
                j += 1;
            }
            let token = rest[i..j].trim_end_matches(':');
            if token.contains("::") {
                out.push(token.to_string());
            }
            i = j.max(i + 1);
        } else {
            i += 1;
        }
    }
    out
}

/// The module a path names, seen from module `from`, if it is one of the crate's.
fn target(path: &str, from: &str, known: &BTreeSet<String>) -> Option<String> {
    let mut segs: Vec<&str> = path.split("::").collect();
    let mut base: Vec<&str> = if from.is_empty() {
        Vec::new()
    } else {
        from.split("::").collect()
    };
    match segs.first().copied() {
        Some("crate") => {
            base.clear();
            segs.remove(0);
        }
        Some("self") => {
            segs.remove(0);
        }
        Some("super") => {
            while segs.first() == Some(&"super") {
                segs.remove(0);
                base.pop()?;
            }
        }
        Some(first) => {
            // A path through a child module of `from`, e.g. `train::run`.
            let child = if from.is_empty() {
                first.to_string()
            } else {
                format!("{from}::{first}")
            };
            if !known.contains(&child) {
                return None;
            }
        }
        None => return None,
    }
    let mut best = None;
    let mut cur = base.join("::");
    if known.contains(&cur) {
        best = Some(cur.clone());
    }
    for s in segs {
        cur = if cur.is_empty() {
            s.to_string()
        } else {
            format!("{cur}::{s}")
        };
        if known.contains(&cur) {
            best = Some(cur.clone());
        } else {
            break;
        }
    }
    best
}

fn is_descendant(module: &str, of: &str) -> bool {
    of.is_empty() || module.starts_with(&format!("{of}::"))
}

/// A cycle in the graph, if there is one.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(node.to_string(), 1);
        stack.push(node.to_string());
        for next in graph.get(node).into_iter().flatten() {
            match state.get(next.as_str()).copied().unwrap_or(0) {
                1 => {
                    let at = stack.iter().position(|n| n == next).expect("on the stack");
                    let mut cycle = stack[at..].to_vec();
                    cycle.push(next.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(next, graph, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(node.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for node in graph.keys() {
        if state.get(node.as_str()).copied().unwrap_or(0) == 0 {
            let mut stack = Vec::new();
            if let Some(c) = visit(node, graph, &mut state, &mut stack) {
                return Some(c);
            }
        }
    }
    None
}

/// The module graph of the crate whose sources are in `src`.
fn graph_of(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mods = modules(src);
    let known: BTreeSet<String> = mods.keys().cloned().collect();
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (module, file) in &mods {
        let code = code_of(&std::fs::read_to_string(file).expect("source file"));
        let edges = graph.entry(module.clone()).or_default();
        for p in paths(&code) {
            if let Some(t) = target(&p, module, &known)
                && t != *module
                && !is_descendant(&t, module)
            {
                edges.insert(t);
            }
        }
    }
    graph
}

#[test]
fn no_crate_has_a_module_import_circle() {
    // The actor crate is one module (its library) beside its binary; dqn-os and dqn-env
    // are flat lists of modules that use none of their siblings' paths through `crate::`.
    for (krate, at_least) in [
        ("common/nn", 3),
        ("common/wire", 15),
        ("common/rollout", 4),
        ("learner", 50),
    ] {
        let graph = graph_of(&workspace().join(krate).join("src"));
        let edges: usize = graph.values().map(BTreeSet::len).sum();
        assert!(
            edges >= at_least,
            "{krate}: the graph was not read ({} modules, {edges} edges)",
            graph.len()
        );
        if let Some(cycle) = find_cycle(&graph) {
            panic!("{krate}: import circle {}", cycle.join(" -> "));
        }
    }
}

/// Which workspace crates each crate may depend on: a crate sees only the layers below
/// it, so the environments and the network never learn of the transport, the transport
/// never of how transitions are made, and nothing below the two processes of them.
const LAYERS: [(&str, &[&str]); 7] = [
    ("dqn-os", &[]),
    ("dqn-env", &[]),
    ("dqn-nn", &["dqn-os", "dqn-env"]),
    ("dqn-wire", &["dqn-os", "dqn-env", "dqn-nn"]),
    ("dqn-rollout", &["dqn-os", "dqn-env", "dqn-nn", "dqn-wire"]),
    (
        "actor",
        &["dqn-os", "dqn-env", "dqn-nn", "dqn-wire", "dqn-rollout"],
    ),
    (
        "learner",
        &["dqn-os", "dqn-env", "dqn-nn", "dqn-wire", "dqn-rollout"],
    ),
];

/// A manifest's package name and the workspace crates its `[dependencies]` name.
fn manifest_deps(text: &str, workspace_crates: &BTreeSet<String>) -> (String, BTreeSet<String>) {
    let (mut name, mut deps, mut section) = (String::new(), BTreeSet::new(), String::new());
    for line in text.lines().map(str::trim) {
        if line.starts_with('[') {
            section = line.trim_matches(['[', ']']).to_string();
            continue;
        }
        let key = line.split(['=', '.', ' ']).next().unwrap_or("");
        if section == "package" && key == "name" {
            name = line.split('"').nth(1).unwrap_or("").to_string();
        }
        if section == "dependencies" && workspace_crates.contains(key) {
            deps.insert(key.to_string());
        }
    }
    (name, deps)
}

/// The layering rule's breaches in `manifests` (package -> its manifest text).
fn layering_breaches(manifests: &[String]) -> Vec<String> {
    let known: BTreeSet<String> = LAYERS.iter().map(|(c, _)| c.to_string()).collect();
    let mut breaches = Vec::new();
    for text in manifests {
        let (name, deps) = manifest_deps(text, &known);
        let Some((_, allowed)) = LAYERS.iter().find(|(c, _)| *c == name) else {
            breaches.push(format!("{name} has no place in LAYERS"));
            continue;
        };
        for dep in deps.iter().filter(|d| !allowed.contains(&d.as_str())) {
            breaches.push(format!("{name} depends on {dep}"));
        }
    }
    breaches
}

#[test]
fn every_crate_depends_only_on_the_layers_below_it() {
    let root = workspace();
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root.join("common"))
        .expect("common/")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join("Cargo.toml").is_file())
        .collect();
    assert!(dirs.len() >= 5, "common/ holds the five library crates");
    dirs.extend([root.join("actor"), root.join("learner")]);
    let manifests: Vec<String> = dirs
        .iter()
        .map(|d| std::fs::read_to_string(d.join("Cargo.toml")).expect("manifest"))
        .collect();
    for text in &manifests {
        let (name, _) = manifest_deps(text, &BTreeSet::new());
        assert!(
            !["common", "utils", "util", "misc", "dqn-common", "dqn-utils"]
                .contains(&name.as_str()),
            "{name}: a crate is named for what it holds"
        );
    }
    assert_eq!(layering_breaches(&manifests), Vec::<String>::new());
}

#[test]
fn the_layering_check_sees_a_crate_reaching_up() {
    let upward = "[package]\nname = \"dqn-env\"\n\n[dependencies]\nrand.workspace = true\ndqn-wire = { workspace = true }\n\n[dev-dependencies]\ndqn-nn.workspace = true\n".to_string();
    let unplaced = "[package]\nname = \"dqn-extra\"\n".to_string();
    assert_eq!(
        layering_breaches(&[upward, unplaced]),
        vec![
            "dqn-env depends on dqn-wire",
            "dqn-extra has no place in LAYERS"
        ]
    );
}

#[test]
fn the_checker_sees_a_circle_through_use_trees_and_inline_paths() {
    let known: BTreeSet<String> = ["", "a", "b", "c", "c::d"].map(String::from).into();
    assert_eq!(
        expand("crate::{a::X, c::{self, d::Y as Z}}"),
        vec!["crate::a::X", "crate::c", "crate::c::d::Y"]
    );
    assert_eq!(
        target("crate::c::d::Y", "a", &known).as_deref(),
        Some("c::d")
    );
    assert_eq!(target("super::b::f", "c::d", &known).as_deref(), Some("c"));
    assert_eq!(target("d::g", "c", &known).as_deref(), Some("c::d"));
    assert_eq!(target("std::fs::read", "a", &known), None);
    let code = code_of(
        "use crate::{b::X};\n// crate::c::Y in a comment\nfn f() { let in_use = 1; crate::c::g(\"crate::a\"); }\n#[cfg(test)]\nmod tests { use crate::a; }\n",
    );
    let seen: Vec<Option<String>> = paths(&code)
        .iter()
        .map(|p| target(p, "a", &known))
        .collect();
    assert_eq!(seen, vec![Some("b".into()), Some("c".into())]);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    graph.entry("a".into()).or_default().insert("b".into());
    graph.entry("b".into()).or_default().insert("c::d".into());
    assert!(find_cycle(&graph).is_none());
    graph.entry("c::d".into()).or_default().insert("a".into());
    assert_eq!(
        find_cycle(&graph),
        Some(
            vec!["a", "b", "c::d", "a"]
                .into_iter()
                .map(String::from)
                .collect()
        )
    );
}

/// `cargo tree` of `args` (packages and features), one crate per line.
fn cargo_tree(args: &[&str]) -> String {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| env!("CARGO").to_string());
    let out = std::process::Command::new(cargo)
        .current_dir(workspace())
        .args(["tree", "--offline", "-e", "normal", "--prefix", "none"])
        .args(args)
        .output()
        .expect("cargo tree runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

#[test]
fn a_local_only_build_has_no_zenoh_quic_or_tls() {
    let local = cargo_tree(&["-p", "actor", "-p", "dqn-rollout", "--no-default-features"]);
    for name in ["zenoh ", "quinn ", "rustls ", "tokio "] {
        assert!(!local.contains(name), "a local-only build pulls {name}");
    }
    let full = cargo_tree(&["-p", "actor", "-p", "dqn-rollout"]);
    assert!(
        full.contains("zenoh "),
        "the default build has the remote transport"
    );
}

#[test]
fn the_training_core_builds_without_the_application_or_zenoh() {
    let core = cargo_tree(&["-p", "learner", "--no-default-features"]);
    for name in [
        "clap ",
        "plotters ",
        "png ",
        "ab_glyph ",
        "rcgen ",
        "zenoh ",
        "quinn ",
    ] {
        assert!(!core.contains(name), "the core pulls {name}");
    }
    assert!(
        cargo_tree(&["-p", "learner"]).contains("plotters "),
        "the application has the figures"
    );
}
