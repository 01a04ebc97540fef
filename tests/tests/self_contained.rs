//! The repository needs nothing beside it: no source, test, bench or script reads a path
//! that leaves the checkout (a fresh clone has nothing next to it, so such a read fails
//! there and only there).
//!
//! Two rules, over every Rust, Python, shell and TOML file and the scripts of `.ci/` and
//! `scripts/`: no file names the folders that sit beside the checkout on a developer's
//! machine (the shared data and tools, the tool library), and no relative path climbs out
//! of the checkout, whether it is resolved from the file's own folder or from its crate's
//! (`include_bytes!` resolves from the first, `CARGO_MANIFEST_DIR` and a test's working
//! directory are the second).

use integration_tests::repo;
use std::path::{Component, Path, PathBuf};

/// Names of what lies beside the checkout on a developer's machine, spelled so that this
/// file does not hold them itself.
fn neighbours() -> [String; 3] {
    [
        format!("..{}shared", '/'),
        format!("shared{}data", '/'),
        format!(".{}", "library/"),
    ]
}

/// Every run of `..` segments in `line` with the path that follows it.
fn climbing_paths(line: &str) -> Vec<&str> {
    let bytes = line.as_bytes();
    let path_char = |b: u8| b.is_ascii_alphanumeric() || b"._-/".contains(&b);
    let mut found = Vec::new();
    let mut i = 0;
    while i + 1 < bytes.len() {
        let starts_token = i == 0 || !path_char(bytes[i - 1]) || bytes[i - 1] == b'/';
        if starts_token && bytes[i] == b'.' && bytes[i + 1] == b'.' {
            let end = (i..bytes.len())
                .find(|&j| !path_char(bytes[j]))
                .unwrap_or(bytes.len());
            let token = &line[i..end];
            if token == ".." || token.starts_with("../") {
                found.push(token);
            }
            i = end;
        } else {
            i += 1;
        }
    }
    found
}

/// `path` taken from `base` without touching the disk; None once it climbs above `/`.
fn resolve(base: &Path, path: &str) -> Option<PathBuf> {
    let mut out = base.to_path_buf();
    for part in Path::new(path).components() {
        let went = match part {
            Component::ParentDir => out.pop(),
            Component::Normal(p) => {
                out.push(p);
                true
            }
            _ => true,
        };
        if !went {
            return None;
        }
    }
    Some(out)
}

/// What in `text` (a file in `dir`, of the crate in `krate`, inside `root`) reaches outside
/// `root`: one line per finding.
fn violations(text: &str, dir: &Path, krate: &Path, root: &Path) -> Vec<String> {
    let mut found = Vec::new();
    for (n, line) in text.lines().enumerate() {
        for name in neighbours() {
            if line.contains(&name) {
                found.push(format!("line {}: names `{name}`", n + 1));
            }
        }
        for path in climbing_paths(line) {
            let inside = [dir, krate]
                .iter()
                .any(|base| resolve(base, path).is_some_and(|p| p.starts_with(root)));
            if !inside {
                found.push(format!("line {}: `{path}` leaves the repository", n + 1));
            }
        }
    }
    found
}

/// The files the rules apply to, below `dir`.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for entry in entries {
        let path = entry.expect("a directory entry").path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if path.is_dir() {
            if !matches!(name, "target" | ".git" | "runs" | "__pycache__") {
                sources(&path, out);
            }
            continue;
        }
        let script_dir = path
            .parent()
            .and_then(Path::file_name)
            .is_some_and(|d| d == ".ci" || d == "scripts");
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        if script_dir || matches!(ext, "rs" | "py" | "sh" | "toml") {
            out.push(path);
        }
    }
}

/// The nearest folder at or above `file`'s with a Cargo.toml (its crate), else its own.
fn crate_of(file: &Path, root: &Path) -> PathBuf {
    let dir = file.parent().expect("a file has a folder");
    dir.ancestors()
        .take_while(|d| d.starts_with(root))
        .find(|d| d.join("Cargo.toml").is_file())
        .unwrap_or(dir)
        .to_path_buf()
}

#[test]
fn no_source_reads_a_path_outside_the_repository() {
    let root = repo().canonicalize().expect("the repository exists");
    let this = root.join("tests/tests/self_contained.rs");
    let mut files = Vec::new();
    sources(&root, &mut files);
    assert!(
        files.len() > 50 && files.iter().any(|f| f.ends_with(".ci/run")),
        "the walk found too little: {} files",
        files.len()
    );
    let mut problems = Vec::new();
    for file in files.iter().filter(|f| **f != this) {
        let Ok(text) = std::fs::read_to_string(file) else {
            continue;
        };
        let dir = file.parent().expect("a folder");
        for v in violations(&text, dir, &crate_of(file, &root), &root) {
            problems.push(format!("{}: {v}", file.display()));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn the_rules_catch_a_neighbour_and_a_climb_but_not_a_path_inside() {
    let root = Path::new("/r");
    let tests = root.join("tests");
    let in_tests = tests.join("tests");
    let find = |text: &str| violations(text, &in_tests, &tests, root);
    let neighbour = format!(r#"join("../../{}/x.csv")"#, "shared/data");
    assert_eq!(find(&neighbour).len(), 2, "{:?}", find(&neighbour));
    assert_eq!(find(r#"join("../../../etc")"#).len(), 1);
    assert_eq!(find("cd \"$(dirname \"$0\")/../../..\"").len(), 1);
    assert!(find(r#"include_bytes!("../data/x.bin")"#).is_empty());
    assert!(find(r#"join("../target/test-venv")"#).is_empty());
    assert!(find(r#"join("..")"#).is_empty());
    assert!(find("a..b and 1..=10 and x[..n]").is_empty());
}
