//! The layer order, checked (issue 20): every `crate::` path in `src/` (outside
//! comments; `src/bin` is a client of the library, not a layer) must name a top-level
//! module that comes *before* its own in the order ARCHITECTURE.md declares, on its
//! line `Layer order (bottom first): a → b → …`. A cycle between top-level modules is
//! then impossible, and a new import against the order fails here with the file and
//! line that made it.

use std::collections::BTreeMap;
use std::path::Path;

/// The top-level modules a line refers to through `crate::` (also inside
/// `crate::{a::X, b}` groups), comments stripped first.
fn crate_refs(line: &str) -> Vec<String> {
    let code = match line.find("//") {
        Some(i) => &line[..i],
        None => line,
    };
    let mut refs = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        // `iar_crate::` or `$crate::` are not the crate's own paths.
        let before = rest[..i].chars().next_back();
        rest = &rest[i + "crate::".len()..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '$') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            // The top-level names of a group: each identifier at depth 1 that starts
            // an item (after `{` or `,`).
            let mut depth = 1;
            let mut at_item = true;
            let mut ident = String::new();
            for c in group.chars() {
                if c.is_alphanumeric() || c == '_' {
                    if at_item {
                        ident.push(c);
                    }
                    continue;
                }
                if !ident.is_empty() {
                    refs.push(std::mem::take(&mut ident));
                    at_item = false;
                }
                match c {
                    '{' => depth += 1,
                    '}' => {
                        depth -= 1;
                        if depth == 0 {
                            break;
                        }
                    }
                    ',' if depth == 1 => at_item = true,
                    c if c.is_whitespace() => {}
                    _ => at_item = false,
                }
            }
        } else {
            let name: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() {
                refs.push(name);
            }
        }
    }
    refs
}

/// The top-level module a file of `src/` belongs to (`engine/zupt.rs` → `engine`).
fn top_module(path: &str) -> &str {
    path.split('/')
        .next()
        .unwrap_or_default()
        .trim_end_matches(".rs")
}

/// The declared order from ARCHITECTURE.md's `Layer order` line.
fn declared_order(architecture: &str) -> Result<Vec<String>, String> {
    let line = architecture
        .lines()
        .find(|l| l.trim_start().starts_with("Layer order (bottom first):"))
        .ok_or("ARCHITECTURE.md has no `Layer order (bottom first): …` line")?;
    let list = line.split_once(':').map(|(_, l)| l).unwrap_or_default();
    let order: Vec<String> = list
        .split('→')
        .map(|m| m.trim().trim_matches('`').to_string())
        .filter(|m| !m.is_empty())
        .collect();
    if order.len() < 2 {
        return Err(format!(
            "the layer order line lists {} modules",
            order.len()
        ));
    }
    Ok(order)
}

/// Each violation, as `file:line: a imports b (b is above a)`; `files` is
/// `(path relative to src, contents)` and `modules` the crate's top-level modules.
fn violations(order: &[String], modules: &[String], files: &[(String, String)]) -> Vec<String> {
    let rank: BTreeMap<&str, usize> = order
        .iter()
        .enumerate()
        .map(|(i, m)| (m.as_str(), i))
        .collect();
    let mut out = Vec::new();
    for m in modules {
        if !rank.contains_key(m.as_str()) {
            out.push(format!("module `{m}` is not in the declared layer order"));
        }
    }
    for m in order {
        if !modules.contains(m) {
            out.push(format!(
                "the layer order names `{m}`, which is not a module of src/"
            ));
        }
    }
    for (path, text) in files {
        let own = top_module(path);
        let Some(&own_rank) = rank.get(own) else {
            continue;
        };
        for (n, line) in text.lines().enumerate() {
            if line.trim_start().starts_with("//") {
                continue;
            }
            for r in crate_refs(line) {
                if r == own {
                    continue;
                }
                match rank.get(r.as_str()) {
                    Some(&k) if k < own_rank => {}
                    Some(_) => out.push(format!(
                        "src/{path}:{}: `{own}` imports `{r}`, which the layer order puts above it",
                        n + 1
                    )),
                    // A crate-root item (`crate::shown_path`) is below everything.
                    None => {}
                }
            }
        }
    }
    out
}

/// The external crates a module must not name (its invariant in ARCHITECTURE.md):
/// `daemon` knows no tonic or prost — only `grpc` does.
const FORBIDDEN_CRATES: &[(&str, &[&str])] = &[("daemon", &["tonic", "prost"])];

/// Each use of a forbidden crate, as `file:line: module names crate`.
fn forbidden_uses(files: &[(String, String)]) -> Vec<String> {
    let mut out = Vec::new();
    for (path, text) in files {
        let own = top_module(path);
        let Some((_, crates)) = FORBIDDEN_CRATES.iter().find(|(m, _)| *m == own) else {
            continue;
        };
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or_default();
            for c in *crates {
                let hit = code.match_indices(&format!("{c}::")).any(|(i, _)| {
                    !code[..i]
                        .chars()
                        .next_back()
                        .is_some_and(|p| p.is_alphanumeric() || p == '_' || p == ':')
                });
                if hit {
                    out.push(format!("src/{path}:{}: `{own}` names `{c}`", n + 1));
                }
            }
        }
    }
    out
}

fn rust_files(dir: &Path, rel: &str, out: &mut Vec<(String, String)>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        let r = if rel.is_empty() {
            name.clone()
        } else {
            format!("{rel}/{name}")
        };
        if p.is_dir() {
            if r != "bin" {
                rust_files(&p, &r, out);
            }
        } else if name.ends_with(".rs") {
            out.push((r, std::fs::read_to_string(&p).unwrap()));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn the_source_keeps_the_declared_layer_order() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let arch = std::fs::read_to_string(root.join("ARCHITECTURE.md")).unwrap();
        let order = declared_order(&arch).unwrap();
        let mut files = Vec::new();
        rust_files(&root.join("src"), "", &mut files);
        let lib = std::fs::read_to_string(root.join("src/lib.rs")).unwrap();
        let modules: Vec<String> = lib
            .lines()
            .filter_map(|l| {
                l.strip_prefix("pub mod ")
                    .or_else(|| l.strip_prefix("mod "))
            })
            .map(|m| m.trim_end_matches(';').to_string())
            .filter(|m| m != "layering")
            .collect();
        assert!(
            modules.len() > 10,
            "read {} modules from lib.rs",
            modules.len()
        );
        let mut v = violations(&order, &modules, &files);
        v.extend(forbidden_uses(&files));
        assert!(v.is_empty(), "the layering is broken:\n{}", v.join("\n"));
    }

    #[test]
    fn an_upward_import_and_a_cycle_are_caught_and_comments_are_not() {
        let order = s(&["units", "das", "engine"]);
        let modules = order.clone();
        let files = vec![
            (
                "units.rs".to_string(),
                "// crate::engine in a comment\n".to_string(),
            ),
            (
                "das/mod.rs".to_string(),
                "use crate::units::G;\nuse crate::{units, engine::Engine};\n".to_string(),
            ),
            (
                "engine/mod.rs".to_string(),
                "use crate::das::Das; // crate::x\n".to_string(),
            ),
        ];
        let v = violations(&order, &modules, &files);
        assert_eq!(v.len(), 1, "{v:?}");
        assert!(
            v[0].starts_with("src/das/mod.rs:2: `das` imports `engine`"),
            "{v:?}"
        );
        // A module outside the order, and an order naming a missing module.
        let v = violations(&s(&["units", "ghost"]), &s(&["units", "das"]), &[]);
        assert_eq!(v.len(), 2, "{v:?}");
    }

    #[test]
    fn the_daemon_naming_tonic_is_caught_but_not_in_a_comment() {
        let files = vec![
            (
                "daemon/tls.rs".to_string(),
                "// tonic::x\nuse tonic::transport;\n".to_string(),
            ),
            (
                "grpc/server.rs".to_string(),
                "use tonic::transport;\n".to_string(),
            ),
            (
                "daemon/a.rs".to_string(),
                "let p = my_prost::x; iar_tonic::y;\n".to_string(),
            ),
        ];
        assert_eq!(
            forbidden_uses(&files),
            vec!["src/daemon/tls.rs:2: `daemon` names `tonic`".to_string()]
        );
    }

    #[test]
    fn groups_and_paths_are_read_as_the_compiler_reads_them() {
        assert_eq!(crate_refs("use crate::a::b;"), s(&["a"]));
        assert_eq!(
            crate_refs("use crate::{a::{x, y}, b, c::D};"),
            s(&["a", "b", "c"])
        );
        assert_eq!(
            crate_refs("let x = crate::k::f(crate::m::G); // crate::z"),
            s(&["k", "m"])
        );
        assert_eq!(
            crate_refs("$crate::q::r; my_crate::p"),
            Vec::<String>::new()
        );
        assert_eq!(
            declared_order("x\nLayer order (bottom first): `a` → `b` → c\n").unwrap(),
            s(&["a", "b", "c"])
        );
    }
}
