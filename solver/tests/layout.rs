//! The solver's layout rules, checked on its source: the physics core reads
//! no scene and records no run, and no module imports one that imports it
//! back (directly or through others).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Every `.rs` file under `dir`, relative to `src`.
fn sources(src: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            sources(src, &p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p.strip_prefix(src).unwrap().to_path_buf());
        }
    }
}

/// The code of a file without its test module and comments.
fn code(text: &str) -> String {
    let body = text.split("#[cfg(test)]").next().unwrap_or(text);
    body.lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n")
}

/// The module paths (`crate::a::b`) a file refers to.
fn crate_paths(code: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    for (i, _) in code.match_indices("crate::") {
        let rest = &code[i + "crate::".len()..];
        let path: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':').collect();
        out.push(path.split("::").filter(|s| !s.is_empty()).map(String::from).collect());
    }
    out
}

/// The file of the longest module prefix of `path` that exists.
fn resolve(files: &BTreeSet<PathBuf>, path: &[String]) -> Option<PathBuf> {
    for n in (1..=path.len()).rev() {
        let stem: PathBuf = path[..n].iter().collect();
        for f in [stem.with_extension("rs"), stem.join("mod.rs")] {
            if files.contains(&f) {
                return Some(f);
            }
        }
    }
    None
}

fn graph() -> BTreeMap<PathBuf, BTreeSet<PathBuf>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut list = Vec::new();
    sources(&src, &src, &mut list);
    let files: BTreeSet<PathBuf> = list.iter().cloned().collect();
    let mut g = BTreeMap::new();
    for f in &list {
        let text = std::fs::read_to_string(src.join(f)).unwrap();
        // A folder's mod.rs re-exports its children: that is not an import.
        let code: String =
            code(&text).lines().filter(|l| !l.trim_start().starts_with("pub use")).collect::<Vec<_>>().join("\n");
        let deps: BTreeSet<PathBuf> =
            crate_paths(&code).iter().filter_map(|p| resolve(&files, p)).filter(|d| d != f).collect();
        g.insert(f.clone(), deps);
    }
    g
}

#[test]
fn the_core_reads_no_scene_and_records_no_run() {
    let mut bad = Vec::new();
    for (f, deps) in graph() {
        if !f.starts_with("core") {
            continue;
        }
        for d in deps {
            if d.starts_with("spec") || d.starts_with("run") {
                bad.push(format!("{} imports {}", f.display(), d.display()));
            }
        }
    }
    assert!(bad.is_empty(), "the core must not depend on the scene or the run: {bad:#?}");
}

#[test]
fn the_spec_does_not_depend_on_the_run() {
    for (f, deps) in graph() {
        if f.starts_with("spec") {
            assert!(!deps.iter().any(|d| d.starts_with("run")), "{} imports the run layer: {deps:?}", f.display());
        }
    }
}

#[test]
fn no_module_imports_itself_through_others() {
    let g = graph();
    // Depth-first search for a back edge.
    fn visit(
        g: &BTreeMap<PathBuf, BTreeSet<PathBuf>>,
        f: &PathBuf,
        stack: &mut Vec<PathBuf>,
        done: &mut BTreeSet<PathBuf>,
    ) -> Option<Vec<PathBuf>> {
        if let Some(i) = stack.iter().position(|s| s == f) {
            return Some(stack[i..].to_vec());
        }
        if done.contains(f) {
            return None;
        }
        stack.push(f.clone());
        for d in g.get(f).into_iter().flatten() {
            if let Some(c) = visit(g, d, stack, done) {
                return Some(c);
            }
        }
        stack.pop();
        done.insert(f.clone());
        None
    }
    let mut done = BTreeSet::new();
    for f in g.keys() {
        if let Some(cycle) = visit(&g, f, &mut Vec::new(), &mut done) {
            panic!("import cycle: {:?}", cycle.iter().map(|p| p.display().to_string()).collect::<Vec<_>>());
        }
    }
    assert!(g.len() > 20, "only {} source files found", g.len());
}
