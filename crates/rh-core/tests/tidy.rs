//! Tidy checks over the whole workspace, in the manner of rust-analyzer's tidy tests:
//! - no import cycles between the files of a crate;
//! - the repository stands alone: no path into a sibling checkout, no pointer to design notes,
//!   work sessions or tickets kept outside it;
//! - the dependency contracts between the crates ([`CONTRACTS`]).
//!
//! Only std. The Rust "parser" is a small lexer that drops comments and literals, drops
//! `#[cfg(test)] mod … { … }` blocks by brace counting, and reads the `crate::`, `super::`,
//! `self::` and child-module paths (use trees included) from the tokens that are left.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

/// One crate's dependency contract, checked against the `[dependencies]` of its Cargo.toml (not
/// dev-dependencies). Crates that do not exist (yet) are not checked.
struct Contract {
    name: &'static str,
    /// The only `rh-*` crates it may depend on (`None`: any).
    only: Option<&'static [&'static str]>,
    /// Crates it must never depend on.
    never: &'static [&'static str],
    /// The only crates that may depend on it (`None`: any).
    used_only_by: Option<&'static [&'static str]>,
}

#[rustfmt::skip]
const CONTRACTS: &[Contract] = &[
    Contract { name: "rh-core",   only: Some(&[]),                                 never: &["tch"], used_only_by: None },
    Contract { name: "rh-hand",   only: Some(&["rh-core"]),                        never: &["tch"], used_only_by: None },
    Contract { name: "rh-light",  only: Some(&["rh-core"]),                        never: &["tch"], used_only_by: None },
    Contract { name: "rh-volume", only: Some(&["rh-core", "rh-light"]),            never: &["rh-hand", "tch"], used_only_by: None },
    Contract { name: "rh-stage",  only: Some(&["rh-core", "rh-hand", "rh-light"]), never: &["tch"], used_only_by: None },
    Contract { name: "rh-nets",   only: Some(&[]),                                 never: &[], used_only_by: None },
    Contract { name: "rh-infer",  only: None, never: &["rh-stage", "rh-train"],    used_only_by: None },
    Contract { name: "rh-eval",   only: None, never: &[],                          used_only_by: Some(&["rhands"]) },
];

const SKIP_DIRS: &[&str] = &["target", ".git", "runs"];
const BINARY_EXTS: &[&str] = &["png", "glb", "hdr", "exr", "gif", "safetensors"];
const THIS_FILE: &str = "crates/rh-core/tests/tidy.rs";

fn workspace_root() -> PathBuf {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
    root.canonicalize().unwrap_or_else(|_| root.to_path_buf())
}

/// Every file under `dir`, sorted, skipping [`SKIP_DIRS`].
fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = fs::read_dir(dir).into_iter().flatten().flatten().map(|e| e.path()).collect();
    entries.sort();
    for path in entries {
        if !path.is_dir() {
            out.push(path);
        } else if !path.file_name().is_some_and(|n| SKIP_DIRS.iter().any(|s| n == *s)) {
            walk(&path, out);
        }
    }
}

/// The `crates/*` and `apps/*` folders that hold a Cargo.toml.
fn crate_dirs(root: &Path) -> Vec<PathBuf> {
    let groups = ["crates", "apps"].map(|g| fs::read_dir(root.join(g)).into_iter().flatten().flatten());
    let mut dirs: Vec<PathBuf> = groups.into_iter().flatten().map(|e| e.path()).collect();
    dirs.retain(|d| d.join("Cargo.toml").is_file());
    dirs.sort();
    dirs
}

fn rel(root: &Path, path: &Path) -> String {
    path.strip_prefix(root).unwrap_or(path).to_string_lossy().replace('\\', "/")
}

// ---------------------------------------------------------------------------------------------
// 1. No import cycles between the files of a crate.

type Token = (String, usize); // text (an identifier, `::` or one punctuation char), line

fn ident_char(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

fn is_ident(t: &str) -> bool {
    t.starts_with(ident_char)
}

/// The tokens of a Rust file, without comments and string/char literals.
fn lex(src: &str) -> Vec<Token> {
    let s: Vec<char> = src.chars().collect();
    let at = |k: usize| s.get(k).copied().unwrap_or('\0');
    let find = |from: usize, stop: &dyn Fn(usize) -> bool| (from..s.len()).find(|&k| stop(k)).unwrap_or(s.len());
    let (mut toks, mut line, mut i) = (Vec::new(), 1, 0);
    while i < s.len() {
        let start = i;
        if at(i) == '/' && at(i + 1) == '/' {
            i = find(i, &|k| s[k] == '\n');
        } else if at(i) == '/' && at(i + 1) == '*' {
            let mut depth = 0; // block comments nest
            while i < s.len() {
                let (open, close) = ((at(i), at(i + 1)) == ('/', '*'), (at(i), at(i + 1)) == ('*', '/'));
                (depth, i) = (depth + i32::from(open) - i32::from(close), i + 1 + usize::from(open || close));
                if depth == 0 {
                    break;
                }
            }
        } else if at(i) == '"' {
            i += 1;
            while i < s.len() && s[i] != '"' {
                i += if s[i] == '\\' { 2 } else { 1 };
            }
            i += 1;
        } else if at(i) == '\'' && (at(i + 1) == '\\' || at(i + 2) == '\'') {
            // A char literal (a lifetime has no closing quote).
            i = find(i + if at(i + 1) == '\\' { 3 } else { 2 }, &|k| s[k] == '\'') + 1;
        } else if ident_char(at(i)) {
            i = find(i, &|k| !ident_char(s[k]));
            let word: String = s[start..i].iter().collect();
            let hashes = (i..s.len()).take_while(|&k| s[k] == '#').count();
            if (word == "r" || word == "br") && at(i + hashes) == '"' {
                // A raw string: up to a `"` followed by as many `#`.
                i = find(i + hashes + 1, &|k| s[k] == '"' && (1..=hashes).all(|h| at(k + h) == '#')) + hashes + 1;
            } else {
                toks.push((word, line));
            }
        } else if at(i) == ':' && at(i + 1) == ':' {
            toks.push(("::".to_string(), line));
            i += 2;
        } else {
            if !at(i).is_whitespace() {
                toks.push((at(i).to_string(), line));
            }
            i += 1;
        }
        line += s[start..i.min(s.len())].iter().filter(|&&c| c == '\n').count();
    }
    toks
}

/// Drops every `#[cfg(test)] mod name { … }`; returns the names of `#[cfg(test)] mod name;` too.
fn drop_test_modules(toks: Vec<Token>) -> (Vec<Token>, Vec<String>) {
    const ATTR: [&str; 7] = ["#", "[", "cfg", "(", "test", ")", "]"];
    let text = |k: usize| toks.get(k).map_or("", |t| t.0.as_str());
    let (mut kept, mut file_modules, mut i) = (Vec::new(), Vec::new(), 0);
    while i < toks.len() {
        let mut j = i + ATTR.len();
        j += usize::from(text(j) == "pub");
        if (0..ATTR.len()).all(|k| text(i + k) == ATTR[k]) && text(j) == "mod" && is_ident(text(j + 1)) {
            if text(j + 2) == ";" {
                file_modules.push(text(j + 1).to_string());
            } else if text(j + 2) == "{" {
                let mut depth = 0;
                for k in j + 2..toks.len() {
                    depth += i32::from(text(k) == "{") - i32::from(text(k) == "}");
                    i = k + 1;
                    if depth == 0 {
                        break;
                    }
                }
                continue;
            }
        }
        kept.push(toks[i].clone());
        i += 1;
    }
    (kept, file_modules)
}

/// Parses a path or use tree at `i` under `path`; pushes each full path with the name it binds
/// (`*` for a glob); returns the index after it.
fn parse_tree(toks: &[Token], mut i: usize, mut path: Vec<String>, out: &mut Vec<(Vec<String>, String)>) -> usize {
    let text = |k: usize| toks.get(k).map_or("", |t| t.0.as_str());
    loop {
        match text(i) {
            "*" => {
                out.push((path, "*".into()));
                return i + 1;
            }
            "{" => {
                i += 1;
                while i < toks.len() && text(i) != "}" {
                    i = if text(i) == "," { i + 1 } else { parse_tree(toks, i, path.clone(), out).max(i + 1) };
                }
                return i + 1;
            }
            t if is_ident(t) => path.push(t.to_string()),
            _ => break,
        }
        if text(i + 1) != "::" {
            i += 1;
            break;
        }
        i += 2;
    }
    let mut name = path.iter().rev().find(|s| *s != "self").cloned().unwrap_or_default();
    if text(i) == "as" && is_ident(text(i + 1)) {
        name = text(i + 1).to_string();
        i += 2;
    }
    if !path.is_empty() {
        out.push((path, name));
    }
    i
}

/// A path from a file to its own crate: where, which, the name it binds, and whether it is in a `pub use`.
struct Ref {
    line: usize,
    path: Vec<String>,
    name: String,
    pub_use: bool,
}

struct SourceFile {
    rel: String,
    module: Vec<String>,
    lines: Vec<String>,
    refs: Vec<Ref>,
}

/// The module path of a file under `src/` (`None` for `src/bin/` and a `main.rs` beside a `lib.rs`,
/// which are crates of their own).
fn module_of(under_src: &Path, has_lib: bool) -> Option<Vec<String>> {
    let mut parts: Vec<String> = under_src.iter().map(|p| p.to_string_lossy().into_owned()).collect();
    let last = parts.pop()?.strip_suffix(".rs")?.to_string();
    let root_file = parts.is_empty() && (last == "lib" || last == "main");
    if parts.first().is_some_and(|p| p == "bin") || (parts.is_empty() && last == "main" && has_lib) {
        return None;
    }
    if last != "mod" && !root_file {
        parts.push(last);
    }
    Some(parts)
}

fn read_source(root: &Path, module: Vec<String>, path: &Path, test_only: &mut Vec<Vec<String>>) -> SourceFile {
    let text = fs::read_to_string(path).unwrap_or_default();
    let (toks, test_children) = drop_test_modules(lex(&text));
    test_only.extend(test_children.into_iter().map(|c| module.iter().cloned().chain([c]).collect()));
    let children: BTreeSet<&str> =
        toks.windows(3).filter(|w| w[0].0 == "mod" && w[2].0 == ";").map(|w| w[1].0.as_str()).collect();
    let (mut refs, mut i) = (Vec::new(), 0);
    while i < toks.len() {
        let (word, prev) = (toks[i].0.as_str(), if i == 0 { "" } else { toks[i - 1].0.as_str() });
        let is_use = word == "use" && prev != "::";
        let ours = |first: &str| matches!(first, "crate" | "super" | "self") || children.contains(first);
        if !is_use && (!ours(word) || prev == "::" || prev == ".") {
            i += 1;
            continue;
        }
        let mut paths = Vec::new();
        let end = parse_tree(&toks, i + usize::from(is_use), Vec::new(), &mut paths);
        for (path, name) in paths.into_iter().filter(|(p, _)| ours(&p[0]) && (is_use || p.len() >= 2)) {
            refs.push(Ref { line: toks[i].1, path, name, pub_use: is_use && (prev == "pub" || prev == ")") });
        }
        i = end.max(i + 1);
    }
    SourceFile { rel: rel(root, path), module, lines: text.lines().map(str::to_string).collect(), refs }
}

fn display(module: &[String]) -> String {
    if module.is_empty() { "crate".to_string() } else { module.join("::") }
}

/// `(module, name)` → the module a `pub use` in `module` brings `name` from.
type Reexports = BTreeMap<(Vec<String>, String), Vec<String>>;

/// The module a path refers to: the deepest one that exists as a file, then through `pub use`
/// re-exports (so that `crate::Thing` is the module that defines `Thing`, not the crate root).
fn resolve(from: &[String], path: &[String], modules: &BTreeSet<Vec<String>>, reexports: &Reexports) -> Vec<String> {
    let mut abs = from.to_vec();
    for (k, seg) in path.iter().enumerate() {
        match seg.as_str() {
            "crate" if k == 0 => abs.clear(),
            "super" => drop(abs.pop()),
            "self" => {}
            _ => abs.push(seg.clone()),
        }
    }
    let mut depth = (0..=abs.len()).rev().find(|&k| modules.contains(&abs[..k])).unwrap_or(0);
    let mut module = abs[..depth].to_vec();
    for _ in 0..4 {
        match abs.get(depth).and_then(|name| reexports.get(&(module.clone(), name.clone()))) {
            Some(target) if *target != module => (module, depth) = (target.clone(), abs.len()),
            _ => break,
        }
    }
    module
}

/// The strongly connected components of more than one node (Tarjan).
fn cycles(adj: &[Vec<usize>]) -> Vec<Vec<usize>> {
    struct Tarjan<'a> {
        adj: &'a [Vec<usize>],
        index: Vec<usize>, // 0: not visited yet
        low: Vec<usize>,
        stack: Vec<usize>,
        on_stack: Vec<bool>,
        sccs: Vec<Vec<usize>>,
    }
    fn visit(t: &mut Tarjan, v: usize, next: &mut usize) {
        *next += 1;
        (t.index[v], t.low[v], t.on_stack[v]) = (*next, *next, true);
        t.stack.push(v);
        let adj = t.adj;
        for &w in &adj[v] {
            if t.index[w] == 0 {
                visit(t, w, next);
                t.low[v] = t.low[v].min(t.low[w]);
            } else if t.on_stack[w] {
                t.low[v] = t.low[v].min(t.index[w]);
            }
        }
        if t.low[v] == t.index[v] {
            let scc = t.stack.split_off(t.stack.iter().rposition(|&w| w == v).unwrap());
            scc.iter().for_each(|&w| t.on_stack[w] = false);
            if scc.len() > 1 {
                t.sccs.push(scc);
            }
        }
    }
    let n = adj.len();
    let mut t =
        Tarjan { adj, index: vec![0; n], low: vec![0; n], stack: vec![], on_stack: vec![false; n], sccs: vec![] };
    let mut next = 0;
    (0..n).for_each(|v| {
        if t.index[v] == 0 {
            visit(&mut t, v, &mut next)
        }
    });
    t.sccs
}

/// The import cycles of one crate's `src/`, each with the lines that make its edges.
fn crate_cycles(root: &Path, dir: &Path) -> Vec<String> {
    let (src, mut paths, mut test_only) = (dir.join("src"), Vec::new(), Vec::new());
    walk(&src, &mut paths);
    let has_lib = src.join("lib.rs").is_file();
    let mut files: Vec<SourceFile> = (paths.iter().filter(|p| p.extension().is_some_and(|e| e == "rs")))
        .filter_map(|p| Some((module_of(p.strip_prefix(&src).ok()?, has_lib)?, p)))
        .map(|(module, p)| read_source(root, module, p, &mut test_only))
        .collect();
    files.retain(|f| !test_only.iter().any(|t| f.module.starts_with(t)));
    let modules: BTreeSet<Vec<String>> = files.iter().map(|f| f.module.clone()).collect();
    let mut reexports = Reexports::new();
    for f in &files {
        for r in f.refs.iter().filter(|r| r.pub_use && r.name != "*") {
            let target = resolve(&f.module, &r.path, &modules, &Reexports::new());
            reexports.insert((f.module.clone(), r.name.clone()), target);
        }
    }
    // A `pub use` of the module's own descendants (re-exports at the crate root) is structure.
    let mut edges: BTreeMap<(usize, usize), BTreeSet<usize>> = BTreeMap::new();
    for (a, f) in files.iter().enumerate() {
        for r in &f.refs {
            let target = resolve(&f.module, &r.path, &modules, &reexports);
            let structure = r.pub_use && target.starts_with(&f.module);
            if let Some(b) = files.iter().position(|g| g.module == target).filter(|&b| b != a && !structure) {
                edges.entry((a, b)).or_default().insert(r.line);
            }
        }
    }
    let mut adj = vec![Vec::new(); files.len()];
    edges.keys().for_each(|&(a, b)| adj[a].push(b));
    let mut failures = Vec::new();
    for mut scc in cycles(&adj) {
        scc.sort();
        let names: Vec<String> = scc.iter().map(|&k| display(&files[k].module)).collect();
        let mut msg = format!("{}: import cycle between {}", rel(root, dir), names.join(", "));
        for (&(a, b), lines) in edges.iter().filter(|((a, b), _)| scc.contains(a) && scc.contains(b)) {
            for &line in lines {
                let text = files[a].lines.get(line - 1).map_or("", |l| l.trim());
                msg += &format!("\n    {}:{line} -> {}: {text}", files[a].rel, display(&files[b].module));
            }
        }
        failures.push(msg);
    }
    failures
}

/// Files under `tests/`, `benches/` and `examples/` are crates of their own and are not checked.
#[test]
fn no_import_cycles_inside_a_crate() {
    let root = workspace_root();
    let failures: Vec<String> = crate_dirs(&root).iter().flat_map(|dir| crate_cycles(&root, dir)).collect();
    assert!(failures.is_empty(), "{} import cycle(s):\n{}", failures.len(), failures.join("\n"));
}

// ---------------------------------------------------------------------------------------------
// 2. The repository stands alone.

/// The files git tracks or would track (untracked, not ignored); without git, the whole tree.
fn repository_files(root: &Path) -> Vec<PathBuf> {
    let args = ["ls-files", "-z", "--cached", "--others", "--exclude-standard"];
    match Command::new("git").args(args).current_dir(root).output() {
        Ok(out) if out.status.success() => {
            let list = String::from_utf8_lossy(&out.stdout).into_owned();
            let files: BTreeSet<PathBuf> = list.split('\0').filter(|p| !p.is_empty()).map(|p| root.join(p)).collect();
            files.into_iter().collect()
        }
        _ => {
            let mut files = Vec::new();
            walk(root, &mut files);
            files
        }
    }
}

/// What a line points to outside the repository, if anything.
fn outside_reference(line: &str) -> Option<&'static str> {
    // Built with `concat!` so that the patterns do not match their own source.
    const FIXED: &[(&str, &str)] = &[
        (concat!("..", "/shared"), "a path into a sibling checkout"),
        (concat!("design", " §"), "a design-document section"),
        (concat!("design", ".md"), "the design document"),
    ];
    let lower = line.to_lowercase();
    if let Some((_, what)) = FIXED.iter().find(|(pattern, _)| lower.contains(pattern)) {
        return Some(what);
    }
    let starts_word = |k: usize| !lower[..k].chars().next_back().is_some_and(char::is_alphanumeric);
    let digit = |s: &str| s.starts_with(|c: char| c.is_ascii_digit());
    // The word for a work session followed by a number (with a space, a hyphen or nothing), or by `-N`.
    for (k, word) in lower.match_indices(concat!("sess", "ion")).filter(|(k, _)| starts_word(*k)) {
        let after = &lower[k + word.len()..];
        let rest = after.strip_prefix(['-', ' ']).unwrap_or(after);
        if digit(rest) || (after.starts_with("-n") && !rest[1..].starts_with(char::is_alphanumeric)) {
            return Some("a work session");
        }
    }
    // The word for a tracker issue (or its plural) followed by a number, with or without `#`.
    for (k, word) in lower.match_indices(concat!("iss", "ue")).filter(|(k, _)| starts_word(*k)) {
        let rest = &lower[k + word.len()..];
        let rest = rest.strip_prefix('s').unwrap_or(rest);
        let rest = rest.strip_prefix(' ').unwrap_or(rest);
        if digit(rest.strip_prefix('#').unwrap_or(rest)) {
            return Some("an issue number");
        }
    }
    None
}

#[test]
fn repository_stands_alone() {
    let root = workspace_root();
    let mut failures = Vec::new();
    for path in repository_files(&root) {
        let name = rel(&root, &path);
        let ext = path.extension().map(|e| e.to_string_lossy().to_lowercase()).unwrap_or_default();
        if name == THIS_FILE || name.ends_with("Cargo.lock") || BINARY_EXTS.contains(&ext.as_str()) {
            continue;
        }
        let Ok(text) = fs::read_to_string(&path) else { continue }; // not UTF-8 (binary), or deleted
        if text.contains('\0') {
            continue;
        }
        for (k, line) in text.lines().enumerate() {
            if let Some(what) = outside_reference(line) {
                failures.push(format!("{name}:{}: {what}: {}", k + 1, line.trim()));
            }
        }
    }
    assert!(failures.is_empty(), "{} line(s) reach outside the repository:\n{}", failures.len(), failures.join("\n"));
}

// ---------------------------------------------------------------------------------------------
// 3. Crate contracts.

/// The package name and the names in `[dependencies]` (plain and per target) of a Cargo.toml.
fn manifest(path: &Path) -> (String, Vec<String>) {
    let text = fs::read_to_string(path).unwrap_or_default();
    let (mut name, mut deps, mut section) = (String::new(), Vec::new(), String::new());
    for line in text.lines().map(str::trim) {
        if let Some(header) = line.strip_prefix('[') {
            section = header.trim_end_matches(']').trim().to_string();
            deps.extend(section.strip_prefix("dependencies.").map(str::to_string));
            continue;
        }
        let Some((key, value)) = line.split_once('=') else { continue };
        let key = key.trim();
        if key.is_empty() || !key.chars().all(|c| c.is_alphanumeric() || "-_.".contains(c)) {
            continue; // a continuation line of a multi-line value
        }
        if section == "package" && key == "name" {
            name = value.trim().trim_matches('"').to_string();
        }
        if section == "dependencies" || (section.starts_with("target.") && section.ends_with(".dependencies")) {
            deps.push(key.split('.').next().unwrap_or(key).to_string()); // `rh-core.workspace = true`
        }
    }
    (name, deps)
}

#[test]
fn crate_contracts_hold() {
    let root = workspace_root();
    let crates: BTreeMap<String, Vec<String>> =
        crate_dirs(&root).iter().map(|dir| manifest(&dir.join("Cargo.toml"))).collect();
    let mut failures = Vec::new();
    for c in CONTRACTS {
        let Some(deps) = crates.get(c.name) else { continue };
        for dep in deps {
            if let Some(only) = c.only.filter(|only| dep.starts_with("rh-") && !only.contains(&dep.as_str())) {
                failures.push(format!("{} depends on {dep}; of the rh-* crates it may use only {only:?}", c.name));
            }
            if c.never.contains(&dep.as_str()) {
                failures.push(format!("{} must not depend on {dep}", c.name));
            }
        }
        let Some(users) = c.used_only_by else { continue };
        for (user, deps) in &crates {
            if !users.contains(&user.as_str()) && deps.iter().any(|d| d == c.name) {
                failures.push(format!("{user} depends on {}, which only {users:?} may use", c.name));
            }
        }
    }
    assert!(failures.is_empty(), "crate contracts broken:\n{}", failures.join("\n"));
}
