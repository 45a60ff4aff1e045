//! The dependency rule of ARCHITECTURE.md, checked over the source: a module may use only
//! modules of lower layers (core ← backends ← composition ← evaluation ← service ← CLI), so
//! a change to the service can never reach into the tracker core's build, and the core never
//! learns about ONNX Runtime.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Every top-level module and its rank; a module may use only modules of a strictly lower rank.
/// Keep this table and ARCHITECTURE.md's code map in step.
const LAYERS: &[(&str, u32)] = &[
    // core: data, geometry and the tracking step
    ("error", 0),
    ("geometry", 1),
    ("kitti", 2),
    ("picture", 2),
    ("recording", 3),
    ("bev", 3),
    ("scan", 3),
    ("sim", 3),
    ("stats", 3),
    ("tracker", 4),
    ("config", 5),
    ("sequence", 5),
    // backends: inference and the learned parts
    ("infer", 2),
    ("learned", 6),
    // composition: options + model set → tracker
    ("compose", 7),
    // measurement and evaluation
    ("bench", 8),
    ("eval", 9),
    // service and its clients
    ("server", 10),
    ("fleet", 11),
    // the command line
    ("cli", 12),
];

fn rank(module: &str) -> Option<u32> {
    LAYERS.iter().find(|(m, _)| *m == module).map(|(_, r)| *r)
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for entry in entries {
        let path = entry.expect("a readable directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The top-level modules `source` names through `crate::`, outside comments and the test
/// module at the end of the file (tests may build on anything).
fn used_modules(source: &str) -> BTreeSet<String> {
    let code = source.split("#[cfg(test)]").next().unwrap_or_default();
    let mut used = BTreeSet::new();
    for line in code.lines() {
        let line = line.split("//").next().unwrap_or_default();
        for (at, _) in line.match_indices("crate::") {
            let rest = &line[at + "crate::".len()..];
            if let Some(group) = rest.strip_prefix('{') {
                let group = group.split('}').next().unwrap_or_default();
                used.extend(group.split(',').filter_map(first_segment));
            } else if let Some(name) = first_segment(rest) {
                used.insert(name);
            }
        }
    }
    used
}

fn first_segment(path: &str) -> Option<String> {
    let name: String = path
        .trim_start()
        .chars()
        .take_while(|c| c.is_alphanumeric() || *c == '_')
        .collect();
    (!name.is_empty()).then_some(name)
}

/// The top-level module a file under `src/` belongs to; None for the crate root and binary.
fn owner(src: &Path, file: &Path) -> Option<String> {
    let relative = file.strip_prefix(src).ok()?;
    let first = relative.components().next()?.as_os_str().to_str()?;
    let module = first.strip_suffix(".rs").unwrap_or(first);
    (!matches!(module, "lib" | "main" | "layering")).then(|| module.to_string())
}

/// Who uses whom: each top-level module and the modules its files name (itself excluded), with
/// the file that names each first.
fn module_graph(src: &Path) -> BTreeMap<String, BTreeMap<String, PathBuf>> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    let mut graph: BTreeMap<String, BTreeMap<String, PathBuf>> = BTreeMap::new();
    for file in files {
        let Some(module) = owner(src, &file) else {
            continue;
        };
        let source = std::fs::read_to_string(&file).expect("a readable source file");
        let uses = graph.entry(module.clone()).or_default();
        for used in used_modules(&source) {
            if used != module && !matches!(used.as_str(), "Error" | "Result") {
                uses.entry(used).or_insert_with(|| file.clone());
            }
        }
    }
    graph
}

fn violations(src: &Path) -> Vec<String> {
    let mut found = Vec::new();
    for (module, uses) in module_graph(src) {
        let Some(own) = rank(&module) else {
            found.push(format!("module {module} has no layer"));
            continue;
        };
        for (used, file) in uses {
            match rank(&used) {
                Some(r) if r < own => {}
                Some(r) => found.push(format!(
                    "{}: {module} (layer {own}) uses {used} (layer {r})",
                    file.display()
                )),
                None => found.push(format!("{}: uses unknown module {used}", file.display())),
            }
        }
    }
    found
}

#[test]
fn no_module_uses_one_of_its_own_layer_or_above() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let found = violations(&src);
    assert!(
        found.is_empty(),
        "layering violations:\n{}",
        found.join("\n")
    );
}

/// Prints who uses whom (`cargo test --lib layering -- --nocapture`), the dependency list of
/// ARCHITECTURE.md.
#[test]
fn the_module_graph_covers_the_crate() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let graph = module_graph(&src);
    for (module, uses) in &graph {
        let uses: Vec<&str> = uses.keys().map(String::as_str).collect();
        println!("{module:<9} uses {}", uses.join(", "));
    }
    assert!(graph.contains_key("tracker") && graph.contains_key("cli"));
}

#[test]
fn every_top_level_module_has_a_layer() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let lib = std::fs::read_to_string(src.join("lib.rs")).expect("src/lib.rs");
    for line in lib.lines() {
        if let Some(name) = line.strip_prefix("pub mod ") {
            let name = name.trim_end_matches(';');
            assert!(rank(name).is_some(), "module {name} has no layer in LAYERS");
        }
    }
}

#[test]
fn the_scanner_sees_paths_groups_and_skips_comments_and_tests() {
    let source = "use crate::geometry::Box3;\nuse crate::{kitti::X, tracker};\n// crate::server\nlet a = crate::eval::run(); // crate::cli\n#[cfg(test)]\nuse crate::fleet;\n";
    let used: Vec<String> = used_modules(source).into_iter().collect();
    assert_eq!(used, ["eval", "geometry", "kitti", "tracker"]);
}
