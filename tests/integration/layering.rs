//! The data flow of `src/lib.rs` holds in the imports: every `crate::` path in a module points
//! to a module of a lower layer. A new module must be given a layer here; a `use` that points
//! up or sideways fails with its file and line.

use std::path::Path;

/// Layers, lowest first; a module may use only modules of lower layers.
const LAYERS: &[&[&str]] = &[
    &["hash", "camera", "frame", "metrics", "progress", "shutdown", "config", "connection", "priority", "fuzz", "allocator"],
    &["dataset", "geometry"],
    &["model"],
    &["batcher"],
    &["preprocess"],
    &["input", "compose"],
    &["grounding", "synth", "capture"],
    &["bundle"],
    &["models"],
    &["finetune", "evaluate"],
    &["fleet"],
    &["api"],
    &["listen"],
    &["server"],
    &["remote"],
];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// Every `crate::NAME` a line of a module's source names, with the line number.
fn uses(source: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (i, line) in source.lines().enumerate() {
        let code = line.split("//").next().unwrap_or_default();
        let mut rest = code;
        while let Some(at) = rest.find("crate::") {
            let name: String = rest[at + 7..].chars().take_while(|c| c.is_ascii_lowercase() || *c == '_').collect();
            out.push((i + 1, name));
            rest = &rest[at + 7..];
        }
    }
    out
}

/// `file:line: module -> other` for each import that does not point down.
fn violations(module: &str, file: &str, source: &str) -> Vec<String> {
    let Some(mine) = layer(module) else {
        return vec![format!("{file}: module `{module}` has no layer in tests/integration/layering.rs")];
    };
    uses(source)
        .into_iter()
        .filter(|(_, other)| other != module)
        .filter(|(_, other)| layer(other).is_none_or(|theirs| theirs >= mine))
        .map(|(line, other)| format!("{file}:{line}: {module} -> {other}"))
        .collect()
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn every_import_in_src_points_down_the_flow() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut bad = Vec::new();
    let mut checked = 0;
    for f in files {
        let rel = f.strip_prefix(&src).unwrap();
        let first = rel.components().next().unwrap().as_os_str().to_string_lossy().trim_end_matches(".rs").to_string();
        if first == "lib" || first == "main" {
            continue; // the crate root declares the modules; the binary sits above them all
        }
        bad.extend(violations(&first, &format!("src/{}", rel.display()), &std::fs::read_to_string(&f).unwrap()));
        checked += 1;
    }
    assert!(checked > 40, "only {checked} files found under src/");
    assert!(bad.is_empty(), "imports against the flow:\n{}", bad.join("\n"));
}

#[test]
fn the_check_refuses_upward_sideways_and_unplaced_imports() {
    assert_eq!(violations("geometry", "g.rs", "use crate::camera::Intrinsics;\nuse crate::geometry::ply;"), Vec::<String>::new());
    assert_eq!(violations("geometry", "g.rs", "use crate::camera::Intrinsics;\nlet x = crate::api::schema::X;"), vec!["g.rs:2: geometry -> api"]);
    assert_eq!(violations("geometry", "g.rs", "use crate::dataset::Sample;"), vec!["g.rs:1: geometry -> dataset"], "same layer is sideways");
    assert_eq!(violations("geometry", "g.rs", "// crate::api in a comment\nuse crate::robot::Arm;"), vec!["g.rs:2: geometry -> robot"]);
    assert_eq!(violations("robot", "r.rs", ""), vec!["r.rs: module `robot` has no layer in tests/integration/layering.rs"]);
}

#[test]
fn every_module_of_the_crate_root_has_a_layer() {
    let lib = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).unwrap();
    let modules: Vec<&str> = lib.lines().filter_map(|l| l.trim().strip_prefix("pub mod ").or_else(|| l.trim().strip_prefix("mod "))).map(|m| m.trim_end_matches(';')).collect();
    assert!(modules.len() > 10);
    let missing: Vec<&&str> = modules.iter().filter(|m| layer(m).is_none()).collect();
    assert!(missing.is_empty(), "modules without a layer: {missing:?}");
}
