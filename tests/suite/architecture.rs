//! The layer order ARCHITECTURE.md promises: a module of `src/` names only modules of a
//! lower layer (never its own layer's siblings, never a higher one).

#![allow(clippy::unwrap_used)]

use std::path::Path;

/// The layers, lowest first.
const LAYERS: &[&[&str]] = &[
    &["error", "rng", "kernels"],
    &["transfer", "device", "io", "collective", "ops"],
    &["data"],
    &["region", "function"],
    &["problem", "model"],
    &["solver", "control", "nn"],
    &["spec", "plot"],
    &["run"],
    &["prelude"],
    &["cli"],
];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// The `crate::x` names in a file's code (comments skipped).
fn uses(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in text.lines() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            rest = &rest[i + 7..];
            // `crate::{a::X, b}` names every module in the braces.
            let names = match rest.strip_prefix('{') {
                Some(group) => group.split('}').next().unwrap_or(""),
                None => rest,
            };
            for part in names.split(',') {
                let name: String = part
                    .trim()
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                out.push(name);
                if !rest.starts_with('{') {
                    break;
                }
            }
        }
    }
    out
}

fn files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn no_module_imports_from_its_own_layer_or_above() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut all = Vec::new();
    files(&src, &mut all);
    let mut wrong = Vec::new();
    let mut seen = 0;
    for path in all {
        let rel = path.strip_prefix(&src).unwrap();
        let top = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let module = top.trim_end_matches(".rs").to_string();
        if module == "lib" || module == "bin" {
            continue;
        }
        let own = layer(&module).unwrap_or_else(|| panic!("`{module}` has no layer here"));
        seen += 1;
        for used in uses(&std::fs::read_to_string(&path).unwrap()) {
            if used == module || used == "Error" || used == "Result" {
                continue;
            }
            match layer(&used) {
                Some(l) if l < own => {}
                _ => wrong.push(format!("{} uses crate::{used}", rel.display())),
            }
        }
    }
    assert!(seen > 40, "only {seen} files read");
    assert!(wrong.is_empty(), "{wrong:#?}");
}
