//! Modules import downward only: no import cycle between the modules of `src/`, between the files
//! inside one of its modules, nor between the page's modules in `www/`. The test reads the sources (it needs no parser crate: a small lexer
//! skips comments and string contents, which is all it takes to find paths and specifiers) and
//! prints the cycle it finds with the line each edge comes from.
//!
//! - `src/`: a node is a top-level module of the library, its submodules included (`agents` is
//!   `src/agents/*`); an edge is a `crate::x` path (in `use` or in code, `use crate::{x, y}` too)
//!   or a `super::` path that leaves the module. The binary (`src/bin`) sees the library as
//!   `lunar_lab::` from outside and is no node.
//! - `www/`: a node is a `www/*.js` file; an edge is a static `import … from './x.js'` (or
//!   `export … from`), a side-effect `import './x.js'`, a dynamic `import('./x.js')`, a
//!   `new URL('./x.js', …)` (how a Worker is started) or a `serviceWorker.register('x.js')`.
//!   The generated `www/pkg/` is no node.
//! - the files of one `src/` module: a node is a file other than the module's root (`mod.rs`),
//!   an edge a path to another file of the same module, directly (`super::state::X`) or through
//!   a name the root re-exports from it (`super::Dqn` for `pub use dqn::Dqn`).
//!
//! And the page keeps no copy of what the module knows: one file starts training workers, one
//! function turns an error into text, no script spells an outcome's name, and index.html writes
//! no env default, range or frame rate (app.js takes them from `env_info`).
#![cfg(not(target_arch = "wasm32"))]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// node -> (node it imports -> where the first such import is, "file:line").
type Graph = BTreeMap<String, BTreeMap<String, String>>;

fn add_edge(graph: &mut Graph, from: &str, to: &str, at: String) {
    graph.entry(to.to_string()).or_default();
    if from != to {
        graph.entry(from.to_string()).or_default().entry(to.to_string()).or_insert(at);
    }
}

/// The first cycle found, as its nodes with the first one repeated at the end.
fn find_cycle(graph: &Graph) -> Option<Vec<String>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        OnPath,
        Done,
    }
    fn visit<'a>(node: &'a str, graph: &'a Graph, marks: &mut BTreeMap<&'a str, Mark>, path: &mut Vec<&'a str>) -> Option<Vec<String>> {
        marks.insert(node, Mark::OnPath);
        path.push(node);
        for next in graph.get(node).into_iter().flat_map(|e| e.keys()) {
            match marks.get(next.as_str()).copied().unwrap_or(Mark::New) {
                Mark::OnPath => {
                    let start = path.iter().position(|n| n == next).expect("a node on the path");
                    let mut cycle: Vec<String> = path[start..].iter().map(|n| n.to_string()).collect();
                    cycle.push(next.clone());
                    return Some(cycle);
                }
                Mark::New => {
                    if let Some(cycle) = visit(next, graph, marks, path) {
                        return Some(cycle);
                    }
                }
                Mark::Done => {}
            }
        }
        path.pop();
        marks.insert(node, Mark::Done);
        None
    }
    let mut marks = BTreeMap::new();
    for node in graph.keys() {
        if marks.get(node.as_str()).copied().unwrap_or(Mark::New) == Mark::New
            && let Some(cycle) = visit(node, graph, &mut marks, &mut Vec::new())
        {
            return Some(cycle);
        }
    }
    None
}

/// "a -> b (a.rs:3) -> a (b.rs:9)".
fn describe(graph: &Graph, cycle: &[String]) -> String {
    let mut text = cycle[0].clone();
    for pair in cycle.windows(2) {
        text.push_str(&format!(" -> {} ({})", pair[1], graph[&pair[0]][&pair[1]]));
    }
    text
}

fn assert_acyclic(what: &str, graph: &Graph) {
    if let Some(cycle) = find_cycle(graph) {
        panic!("import cycle in {what}: {}", describe(graph, &cycle));
    }
}

// ---- a lexer for the little of Rust and JavaScript that matters here --------------------------

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    /// A string literal's contents (JavaScript: also a template without interpolation).
    Str(String),
    /// A template literal with `${…}` in it: a specifier nobody can read statically.
    Template,
    Punct(char),
}

/// Tokens with their 1-based line. Comments vanish; string contents become one token, so an
/// import written in a comment or inside a string is no edge.
fn lex(src: &str, javascript: bool) -> Vec<(Tok, usize)> {
    let chars: Vec<char> = src.chars().collect();
    let mut out: Vec<(Tok, usize)> = Vec::new();
    let mut line = 1;
    let mut i = 0;
    let count_lines = |from: usize, to: usize, line: &mut usize| *line += chars[from..to].iter().filter(|&&c| c == '\n').count();
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        let start = i;
        if c == '\n' {
            line += 1;
            i += 1;
        } else if c.is_whitespace() {
            i += 1;
        } else if c == '/' && next == Some('/') {
            while i < chars.len() && chars[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            // Rust block comments nest; JavaScript's do not.
            let mut depth = 0;
            while i < chars.len() {
                if chars[i] == '/' && chars.get(i + 1) == Some(&'*') && (depth == 0 || !javascript) {
                    depth += 1;
                    i += 2;
                } else if chars[i] == '*' && chars.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
            count_lines(start, i.min(chars.len()), &mut line);
        } else if c == '"' || (javascript && c == '\'') {
            let (text, end) = quoted(&chars, i + 1, c);
            out.push((Tok::Str(text), line));
            count_lines(start, end, &mut line);
            i = end;
        } else if javascript && c == '`' {
            let (tok, end) = template(&chars, i + 1);
            out.push((tok, line));
            count_lines(start, end, &mut line);
            i = end;
        } else if javascript && c == '/' && regex_may_start(out.last().map(|t| &t.0)) {
            i = regex_end(&chars, i + 1);
            out.push((Tok::Str(String::new()), line));
        } else if !javascript && c == 'r' && matches!(next, Some('"') | Some('#')) && raw_string_end(&chars, i + 1).is_some() {
            let end = raw_string_end(&chars, i + 1).expect("checked");
            out.push((Tok::Str(String::new()), line));
            count_lines(start, end, &mut line);
            i = end;
        } else if !javascript && c == 'b' && next == Some('"') {
            let (text, end) = quoted(&chars, i + 2, '"');
            out.push((Tok::Str(text), line));
            count_lines(start, end, &mut line);
            i = end;
        } else if !javascript && c == '\'' {
            // A char literal ('x', '\n', '\u{..}') or a lifetime ('a): only the first is skipped.
            if next == Some('\\') {
                let mut j = i + 2;
                while j < chars.len() && chars[j] != '\'' {
                    j += 1;
                }
                i = j + 1;
            } else if chars.get(i + 2) == Some(&'\'') {
                i += 3;
            } else {
                i += 1;
            }
        } else if c.is_alphanumeric() || c == '_' || (javascript && c == '$') {
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_' || (javascript && chars[i] == '$')) {
                i += 1;
            }
            out.push((Tok::Ident(chars[start..i].iter().collect()), line));
        } else {
            out.push((Tok::Punct(c), line));
            i += 1;
        }
    }
    out
}

/// Contents of a string opened before `from` by `quote`, and the index past its end.
fn quoted(chars: &[char], from: usize, quote: char) -> (String, usize) {
    let mut text = String::new();
    let mut i = from;
    while i < chars.len() && chars[i] != quote {
        if chars[i] == '\\' {
            i += 1;
        }
        if let Some(&c) = chars.get(i) {
            text.push(c);
        }
        i += 1;
    }
    (text, i + 1)
}

/// A template literal opened before `from`; `${…}` parts are skipped by brace count.
fn template(chars: &[char], from: usize) -> (Tok, usize) {
    let mut text = String::new();
    let mut interpolated = false;
    let mut i = from;
    while i < chars.len() && chars[i] != '`' {
        if chars[i] == '\\' {
            i += 2;
            continue;
        }
        if chars[i] == '$' && chars.get(i + 1) == Some(&'{') {
            interpolated = true;
            let mut depth = 0;
            while i < chars.len() {
                match chars[i] {
                    '{' => depth += 1,
                    '}' => {
                        depth -= 1;
                        if depth == 0 {
                            break;
                        }
                    }
                    _ => {}
                }
                i += 1;
            }
            i += 1;
            continue;
        }
        text.push(chars[i]);
        i += 1;
    }
    (if interpolated { Tok::Template } else { Tok::Str(text) }, i + 1)
}

/// Whether a `/` after this token starts a regular expression rather than dividing.
fn regex_may_start(prev: Option<&Tok>) -> bool {
    match prev {
        None => true,
        Some(Tok::Punct(c)) => !matches!(c, ')' | ']' | '}'),
        Some(Tok::Ident(word)) => matches!(word.as_str(), "return" | "typeof" | "case" | "do" | "else" | "in" | "of" | "new" | "delete" | "void" | "throw"),
        Some(_) => false,
    }
}

fn regex_end(chars: &[char], from: usize) -> usize {
    let mut i = from;
    let mut class = false;
    while i < chars.len() && chars[i] != '\n' {
        match chars[i] {
            '\\' => i += 1,
            '[' => class = true,
            ']' => class = false,
            '/' if !class => break,
            _ => {}
        }
        i += 1;
    }
    i + 1
}

/// `r"…"`, `r#"…"#`: the index past the end, if a raw string starts at `from` (after the `r`).
fn raw_string_end(chars: &[char], from: usize) -> Option<usize> {
    let hashes = chars[from..].iter().take_while(|&&c| c == '#').count();
    if chars.get(from + hashes) != Some(&'"') {
        return None;
    }
    let mut i = from + hashes + 1;
    while i < chars.len() {
        if chars[i] == '"' && chars[i + 1..].iter().take(hashes).filter(|&&c| c == '#').count() == hashes {
            return Some(i + 1 + hashes);
        }
        i += 1;
    }
    Some(chars.len())
}

// ---- src/ -------------------------------------------------------------------------------------

/// The module path a file under `src/` defines: `agents/dqn.rs` -> [agents, dqn],
/// `agents/mod.rs` -> [agents], `eval.rs` -> [eval]; `lib.rs` and `bin/*` -> None.
fn module_path(rel: &str) -> Option<Vec<String>> {
    let rel = rel.strip_suffix(".rs")?;
    let mut parts: Vec<String> = rel.split('/').map(str::to_string).collect();
    if parts[0] == "bin" || parts == ["lib"] || parts == ["main"] {
        return None;
    }
    if parts.last().map(String::as_str) == Some("mod") {
        parts.pop();
    }
    Some(parts)
}

/// The first names of the items of a `{a, b::c, self}` group starting at `toks[open]`.
fn group_heads(toks: &[(Tok, usize)], open: usize) -> Vec<String> {
    let mut heads = Vec::new();
    let mut depth = 0;
    let mut expect_head = true;
    for (tok, _) in &toks[open..] {
        match tok {
            Tok::Punct('{') => {
                depth += 1;
                expect_head = depth == 1;
            }
            Tok::Punct('}') => {
                depth -= 1;
                if depth == 0 {
                    break;
                }
            }
            Tok::Punct(',') if depth == 1 => expect_head = true,
            Tok::Ident(name) if depth == 1 && expect_head => {
                heads.push(name.clone());
                expect_head = false;
            }
            _ => {}
        }
    }
    heads
}

/// Whether `::` follows the token at `i`.
fn path_sep_follows(toks: &[(Tok, usize)], i: usize) -> bool {
    toks.get(i + 1).map(|t| &t.0) == Some(&Tok::Punct(':')) && toks.get(i + 2).map(|t| &t.0) == Some(&Tok::Punct(':'))
}

/// Every `crate::…` and `super::…` path one file's code names, as the absolute module path it
/// starts from followed by the segments written after it (in a group `{a, b::c}`, each item's
/// first name), with its line. `$crate::` (a macro's own crate) is left out.
fn rust_paths(path: &[String], src: &str) -> Vec<(Vec<String>, usize)> {
    let toks = lex(src, false);
    let mut paths = Vec::new();
    // Inline `mod x { … }` blocks: `super::` inside one goes up from there.
    let mut inline: Vec<(String, i32)> = Vec::new();
    let mut depth = 0;
    let mut i = 0;
    let ident = |i: usize| match toks.get(i) {
        Some((Tok::Ident(s), _)) => Some(s.as_str()),
        _ => None,
    };
    while i < toks.len() {
        let line = toks[i].1;
        match &toks[i].0 {
            Tok::Punct('{') => depth += 1,
            Tok::Punct('}') => {
                depth -= 1;
                if inline.last().is_some_and(|(_, d)| *d > depth) {
                    inline.pop();
                }
            }
            Tok::Ident(word) if word == "mod" => {
                if let (Some(name), Some((Tok::Punct('{'), _))) = (ident(i + 1), toks.get(i + 2)) {
                    inline.push((name.to_string(), depth + 1));
                }
            }
            Tok::Ident(word) if (word == "crate" || word == "super") && path_sep_follows(&toks, i) => {
                let in_macro = i > 0 && toks[i - 1].0 == Tok::Punct('$');
                // The module the path starts from, then its remaining segments.
                let mut base: Vec<String> = Vec::new();
                let mut j = i;
                if word == "super" {
                    base = path.iter().cloned().chain(inline.iter().map(|(n, _)| n.clone())).collect();
                    while ident(j) == Some("super") && path_sep_follows(&toks, j) {
                        base.pop();
                        j += 3;
                    }
                } else {
                    j += 3;
                }
                let mut found = Vec::new();
                loop {
                    match &toks.get(j).map(|t| &t.0) {
                        Some(Tok::Ident(name)) if path_sep_follows(&toks, j) => {
                            base.push(name.clone());
                            j += 3;
                        }
                        Some(Tok::Ident(name)) => {
                            found.push([base.clone(), vec![name.clone()]].concat());
                            break;
                        }
                        Some(Tok::Punct('{')) => {
                            found.extend(group_heads(&toks, j).into_iter().map(|h| [base.clone(), vec![h]].concat()));
                            break;
                        }
                        _ => {
                            found.push(base.clone());
                            break;
                        }
                    }
                }
                if !in_macro {
                    paths.extend(found.into_iter().filter(|p| !p.is_empty()).map(|p| (p, line)));
                }
                i = j;
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    paths
}

/// The top-level modules one file's code refers to, with the line of each reference.
fn rust_references(path: &[String], src: &str, modules: &[String]) -> Vec<(String, usize)> {
    rust_paths(path, src).into_iter().filter(|(p, _)| modules.contains(&p[0])).map(|(p, line)| (p[0].clone(), line)).collect()
}

/// The module graph of a source tree given as (path under `src/`, contents).
fn rust_graph(files: &[(String, String)]) -> Graph {
    let modules: Vec<String> = files.iter().filter_map(|(rel, _)| module_path(rel)).map(|p| p[0].clone()).collect();
    let mut graph = Graph::new();
    for (rel, src) in files {
        let Some(path) = module_path(rel) else { continue };
        graph.entry(path[0].clone()).or_default();
        for (to, line) in rust_references(&path, src, &modules) {
            add_edge(&mut graph, &path[0], &to, format!("src/{rel}:{line}"));
        }
    }
    graph
}

/// The names a module root re-exports from its files (`pub use dqn::{Dqn, DqnConfig};` in
/// `agents/mod.rs`: `agents::Dqn` -> `agents::dqn`), as full paths.
fn reexports(path: &[String], src: &str, files: &[Vec<String>]) -> BTreeMap<Vec<String>, Vec<String>> {
    let toks = lex(src, false);
    let word = |i: usize, w: &str| matches!(toks.get(i).map(|t| &t.0), Some(Tok::Ident(s)) if s == w);
    let mut out = BTreeMap::new();
    for i in 0..toks.len() {
        let (Some((Tok::Ident(child), _)), true) = (toks.get(i + 2).map(|t| (&t.0, t.1)), word(i, "pub") && word(i + 1, "use")) else { continue };
        let file = [path, &[child.clone()]].concat();
        if !files.contains(&file) || !path_sep_follows(&toks, i + 2) {
            continue;
        }
        let names = match toks.get(i + 5).map(|t| &t.0) {
            Some(Tok::Ident(name)) => vec![name.clone()],
            Some(Tok::Punct('{')) => group_heads(&toks, i + 5),
            _ => Vec::new(),
        };
        for name in names.into_iter().filter(|n| n != "self") {
            out.insert([path, &[name]].concat(), file.clone());
        }
    }
    out
}

/// The graph of the files inside each module: a node is a file that is not its module's root
/// (`agents/state.rs`); an edge is a path from one file to another file of the same module
/// (`super::registry::info`, `crate::agents::state::X`, `super::{state, …}`) or to a name their
/// root re-exports from it (`super::Dqn`). The roots (`mod.rs`) are no nodes: they declare and
/// re-export their files, which share the vocabulary the root defines.
fn file_graph(files: &[(String, String)]) -> Graph {
    let modules: Vec<(Vec<String>, &str)> = files.iter().filter_map(|(rel, _)| module_path(rel).map(|p| (p, rel.as_str()))).collect();
    let paths: Vec<Vec<String>> = modules.iter().map(|(p, _)| p.clone()).collect();
    let root_of = |rel: &str| rel.ends_with("/mod.rs");
    let mut exported = BTreeMap::new();
    for (rel, src) in files {
        if let Some(path) = module_path(rel).filter(|_| root_of(rel)) {
            exported.extend(reexports(&path, src, &paths));
        }
    }
    // The file a path lands in: the longest module prefix, or the file a root re-exports from.
    let file_of = |p: &[String]| -> Option<&(Vec<String>, &str)> {
        (1..=p.len()).rev().find_map(|n| {
            let target: &[String] = exported.get(&p[..n]).map_or(&p[..n], Vec::as_slice);
            modules.iter().find(|(m, _)| m.as_slice() == target)
        })
    };
    let mut graph = Graph::new();
    for (rel, src) in files {
        let Some(path) = module_path(rel).filter(|p| p.len() > 1 && !root_of(rel)) else { continue };
        graph.entry(rel.clone()).or_default();
        for (p, line) in rust_paths(&path, src) {
            let Some((to, to_rel)) = file_of(&p) else { continue };
            if to.len() == path.len() && to[..to.len() - 1] == path[..path.len() - 1] && !root_of(to_rel) {
                add_edge(&mut graph, rel, to_rel, format!("src/{rel}:{line}"));
            }
        }
    }
    graph
}

// ---- www/ -------------------------------------------------------------------------------------

/// The specifier `spec` of a module in `dir` names, as a path relative to www/ (None: a URL or
/// a bare package name).
fn resolve(dir: &str, spec: &str) -> Option<String> {
    if spec.contains(':') || spec.starts_with('/') {
        return None;
    }
    let mut parts: Vec<&str> = dir.split('/').filter(|p| !p.is_empty()).collect();
    for part in spec.split(['?', '#']).next().unwrap_or("").split('/') {
        match part {
            "" | "." => {}
            ".." => {
                parts.pop();
            }
            p => parts.push(p),
        }
    }
    Some(parts.join("/"))
}

/// The specifiers one JavaScript file refers to, with their lines.
fn js_references(src: &str) -> Vec<(String, usize)> {
    let toks = lex(src, true);
    let at = |i: usize| toks.get(i).map(|t| &t.0);
    let word = |i: usize, w: &str| matches!(at(i), Some(Tok::Ident(s)) if s == w);
    let string = |i: usize| match at(i) {
        Some(Tok::Str(s)) => Some(s.clone()),
        _ => None,
    };
    let member = |i: usize| i > 0 && at(i - 1) == Some(&Tok::Punct('.'));
    let mut refs = Vec::new();
    for (i, (_, line)) in toks.iter().enumerate() {
        let spec = if word(i, "from") && !member(i) {
            string(i + 1) // import … from 'x' / export … from 'x'
        } else if word(i, "import") && !member(i) {
            // import 'x' (side effect) / import('x') (dynamic)
            string(i + 1).or_else(|| if at(i + 1) == Some(&Tok::Punct('(')) { string(i + 2) } else { None })
        } else if word(i, "new") && word(i + 1, "URL") && at(i + 2) == Some(&Tok::Punct('(')) {
            string(i + 3) // new Worker(new URL('./worker.js', import.meta.url))
        } else if word(i, "register") && member(i) && at(i + 1) == Some(&Tok::Punct('(')) {
            string(i + 2) // navigator.serviceWorker.register('sw.js')
        } else {
            None
        };
        if let Some(spec) = spec {
            refs.push((spec, *line));
        }
    }
    refs
}

/// The module graph of a page given as (path under www/, contents); only edges between the
/// files given count.
fn js_graph(files: &[(String, String)]) -> Graph {
    let mut graph = Graph::new();
    for (rel, _) in files {
        graph.entry(rel.clone()).or_default();
    }
    for (rel, src) in files {
        let dir = rel.rsplit_once('/').map_or("", |(d, _)| d);
        for (spec, line) in js_references(src) {
            if let Some(to) = resolve(dir, &spec).filter(|t| graph.contains_key(t)) {
                add_edge(&mut graph, rel, &to, format!("www/{rel}:{line}"));
            }
        }
    }
    graph
}

// ---- the real trees ---------------------------------------------------------------------------

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every file under `dir` ending in `ext`, as (path relative to `dir`, contents), skipping `skip`.
fn read_tree(dir: &Path, ext: &str, recurse: bool, skip: &[&str]) -> Vec<(String, String)> {
    fn walk(dir: &Path, base: &Path, ext: &str, recurse: bool, skip: &[&str], out: &mut Vec<(String, String)>) {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir).expect("a readable directory").map(|e| e.expect("an entry").path()).collect();
        entries.sort();
        for path in entries {
            let rel = path.strip_prefix(base).expect("under base").to_string_lossy().replace('\\', "/");
            if skip.contains(&rel.as_str()) {
                continue;
            }
            if path.is_dir() {
                if recurse {
                    walk(&path, base, ext, recurse, skip, out);
                }
            } else if rel.ends_with(ext) {
                out.push((rel, std::fs::read_to_string(&path).expect("a readable source file")));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, ext, recurse, skip, &mut out);
    out
}

fn edge_count(graph: &Graph) -> usize {
    graph.values().map(BTreeMap::len).sum()
}

/// Prints the graph, checks the reader saw the edges `expected` (a reader that sees nothing
/// finds no cycle), then that there is none.
fn check_tree(what: &str, graph: &Graph, expected: &[(&str, &str)]) {
    for (from, edges) in graph {
        for (to, at) in edges {
            println!("{what}: {from} -> {to} ({at})");
        }
    }
    println!("{what}: {} modules, {} edges", graph.len(), edge_count(graph));
    for (from, to) in expected {
        assert!(graph.get(*from).is_some_and(|e| e.contains_key(*to)), "no edge {from} -> {to} found in {what}: the reader is broken");
    }
    assert_acyclic(what, graph);
}

#[test]
fn the_modules_of_src_import_downward_only() {
    let graph = rust_graph(&read_tree(&root().join("src"), ".rs", true, &["bin"]));
    // The agents are built on the network layer; the facade binds the agents.
    check_tree("src/", &graph, &[("agents", "nn"), ("wasm", "agents")]);
}

#[test]
fn the_files_inside_each_module_of_src_import_downward_only() {
    let graph = file_graph(&read_tree(&root().join("src"), ".rs", true, &["bin"]));
    // Every agent saves its state through state.rs; the registry builds each agent (through the
    // name agents/mod.rs re-exports) and reads its table from hyperparams.rs.
    check_tree("src/ files", &graph, &[("agents/dqn.rs", "agents/state.rs"), ("agents/registry.rs", "agents/dqn.rs"), ("agents/registry.rs", "agents/hyperparams.rs")]);
}

/// PPO is the file a student reads to learn the algorithm: it stays short enough to read at one
/// sitting, in the paper's order, with its plumbing (update statistics, the rollout source, the
/// state file) in the files that own it.
#[test]
fn ppo_reads_at_one_sitting() {
    let src = std::fs::read_to_string(root().join("src/agents/ppo.rs")).expect("src/agents/ppo.rs");
    let lines = src.split("#[cfg(test)]").next().unwrap_or_default().lines().count();
    assert!(lines <= 400, "src/agents/ppo.rs is {lines} lines without its tests, more than 400");
}

#[test]
fn the_search_is_a_leaf_and_its_study_sits_above_the_agents_and_the_session() {
    let graph = rust_graph(&read_tree(&root().join("src"), ".rs", true, &["bin"]));
    check_tree("src/", &graph, &[("study", "tune"), ("study", "agents"), ("study", "session")]);
    // The samplers and pruners get the space as plain data: they draw from the RNG, nothing else.
    assert_eq!(graph["tune"].keys().collect::<Vec<_>>(), ["rng"], "tune imports more than the RNG");
    for (from, to) in &graph {
        assert!(!to.contains_key("study") || from == "wasm", "`{from}` imports `study`, which sits above it ({})", to.get("study").map_or("", |s| s.as_str()));
    }
}

#[test]
fn the_modules_of_www_import_downward_only() {
    let graph = js_graph(&read_tree(&root().join("www"), ".js", false, &["pkg"]));
    // The app starts the training and tuning panels, and workers.js starts the training workers of
    // runs and of a study's trials.
    check_tree("www/", &graph, &[("app.js", "train.js"), ("app.js", "tune.js"), ("workers.js", "worker.js"), ("tune.js", "workers.js")]);
}

// ---- the checker on made-up trees: it finds what it is for, and only that ----------------------

fn files(list: &[(&str, &str)]) -> Vec<(String, String)> {
    list.iter().map(|(p, s)| (p.to_string(), s.to_string())).collect()
}

/// The message a test failing on this graph prints.
fn cycle_of(graph: &Graph) -> String {
    describe(graph, &find_cycle(graph).expect("the made-up tree has a cycle"))
}

#[test]
fn a_cycle_through_three_rust_modules_is_found_and_named() {
    let tree = files(&[
        ("lib.rs", "pub mod env; pub mod eval; pub mod agents;"),
        ("env/mod.rs", "mod physics;\nuse crate::agents::Agent;\n"),
        ("env/physics.rs", "use super::Config;\n"),
        ("agents/mod.rs", "pub mod dqn;\n\nuse super::{eval::Stats, rng};\n"),
        ("agents/dqn.rs", "use super::Agent;\n#[cfg(test)]\nmod tests { use super::*; use super::super::Agent; }\n"),
        ("eval.rs", "pub fn evaluate() { let c = crate::env::Config::default(); }\n"),
    ]);
    let graph = rust_graph(&tree);
    assert_eq!(cycle_of(&graph), "agents -> eval (src/agents/mod.rs:3) -> env (src/eval.rs:1) -> agents (src/env/mod.rs:2)");
    // A module's submodules are the module: dqn's and physics' `super::` are no edges.
    assert_eq!(graph["agents"].keys().collect::<Vec<_>>(), ["eval"]);
    assert_eq!(graph["env"].keys().collect::<Vec<_>>(), ["agents"]);
}

#[test]
fn rust_references_in_comments_strings_and_macros_are_no_edges() {
    let tree = files(&[
        ("env/mod.rs", concat!(
            "//! Uses crate::agents in a doc comment.\n",
            "/* crate::agents /* nested */ crate::agents */\n",
            "const S: &str = \"crate::agents::x\";\n",
            "const R: &str = r#\"use crate::agents;\"#;\n",
            "fn f<'a>(x: &'a str) -> char { '\"' }\n",
            "macro_rules! m { () => { $crate::agents::x() }; }\n",
            "pub(crate) fn g() {}\n",
            "use crate::{self as root, nn::{dense, optim}};\n",
        )),
        ("agents/mod.rs", "use crate::env;\n"),
        ("nn/mod.rs", ""),
    ]);
    let graph = rust_graph(&tree);
    assert_eq!(graph["env"].keys().collect::<Vec<_>>(), ["nn"], "only the grouped import is a reference");
    assert!(find_cycle(&graph).is_none());
}

#[test]
fn a_cycle_through_three_js_modules_is_found_by_every_kind_of_import() {
    let tree = files(&[
        ("a.js", "// import { x } from './c.js';\nimport { Run } from './b.js';\nconst s = \"import('./c.js')\";\n"),
        ("b.js", "export function spawn() {\n  return new Worker(new URL('./c.js', import.meta.url), { type: 'module' });\n}\n"),
        ("c.js", "const re = /from '.\\/a.js'/;\nasync function later() { return import(`./a.js`); }\n"),
    ]);
    assert_eq!(cycle_of(&js_graph(&tree)), "a.js -> b.js (www/a.js:2) -> c.js (www/b.js:2) -> a.js (www/c.js:2)");
}

#[test]
fn js_edges_come_from_static_dynamic_worker_and_reexport_specifiers_only() {
    let tree = files(&[
        ("app.js", concat!(
            "import init, * as wasm from './pkg/lunar_lab.js';\n",
            "import './side.js';\n",
            "export { x } from \"./re.js\";\n",
            "const later = () => import('./lazy.js');\n",
            "navigator.serviceWorker.register('sw.js');\n",
            "const rows = Array.from(list); const t = `${a}/b.js`;\n",
            "/* import { y } from './never.js'; */\n",
        )),
        ("side.js", ""),
        ("re.js", ""),
        ("lazy.js", "import { a } from '../www/app.js';\n"),
        ("sw.js", ""),
        ("never.js", ""),
    ]);
    let graph = js_graph(&tree);
    assert_eq!(graph["app.js"].keys().collect::<Vec<_>>(), ["lazy.js", "re.js", "side.js", "sw.js"]);
    // lazy.js -> app.js only if '../www/app.js' resolved to www/app.js: it does not (it names a
    // www/ inside www/), so the only cycle candidate is absent.
    assert!(graph["lazy.js"].is_empty());
    assert!(find_cycle(&graph).is_none());
    let with_back_edge = files(&[("app.js", "import('./lazy.js')"), ("lazy.js", "import { a } from './app.js';")]);
    let graph = js_graph(&with_back_edge);
    assert_eq!(cycle_of(&graph), "app.js -> lazy.js (www/app.js:1) -> app.js (www/lazy.js:1)");
}

// ---- what the module knows has no copy in www/ --------------------------------------------------

fn www_js() -> Vec<(String, String)> {
    read_tree(&root().join("www"), ".js", false, &["pkg"])
}

/// (file, script) for every `new Worker(new URL('script', …))` in the files.
fn worker_starts(files: &[(String, String)]) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for (rel, src) in files {
        let toks: Vec<Tok> = lex(src, true).into_iter().map(|(t, _)| t).collect();
        let ident = |t: &Tok, w: &str| matches!(t, Tok::Ident(s) if s == w);
        for w in toks.windows(7) {
            if ident(&w[0], "new") && ident(&w[1], "Worker") && w[2] == Tok::Punct('(') && ident(&w[3], "new") && ident(&w[4], "URL") && w[5] == Tok::Punct('(') {
                let script = if let Tok::Str(s) = &w[6] { s.clone() } else { "?".into() };
                out.push((rel.clone(), script));
            }
        }
    }
    out
}

/// Files that turn an error into its text themselves (`… .message) || String(…)` or
/// `… .message || String(…)`), not through dom.js's `errorText`.
fn error_text_copies(files: &[(String, String)]) -> Vec<String> {
    let mut out = Vec::new();
    for (rel, src) in files {
        let toks: Vec<Tok> = lex(src, true).into_iter().map(|(t, _)| t).collect();
        let found = toks.iter().enumerate().any(|(i, t)| {
            if !matches!(t, Tok::Ident(s) if s == "String") || i < 3 {
                return false;
            }
            let mut k = i - 1;
            if toks[k] != Tok::Punct('|') || toks[k - 1] != Tok::Punct('|') {
                return false;
            }
            k -= 2;
            while k > 0 && toks[k] == Tok::Punct(')') {
                k -= 1;
            }
            matches!(&toks[k], Tok::Ident(s) if s == "message")
        });
        if found {
            out.push(rel.clone());
        }
    }
    out
}

#[test]
fn the_page_starts_each_kind_of_worker_in_one_place() {
    let starts = worker_starts(&www_js());
    assert_eq!(
        starts,
        [("worker.js".to_string(), "./rollout-worker.js".to_string()), ("workers.js".to_string(), "./worker.js".to_string())],
        "training workers are started by workers.js's startWorker only, rollout workers by the training worker"
    );
    // The finder sees a second start (and one written across lines).
    let copy = files(&[("a.js", "const w = new Worker(\n  new URL('./worker.js', import.meta.url), { type: 'module' });\n// new Worker(new URL('./x.js'))\n")]);
    assert_eq!(worker_starts(&copy), [("a.js".to_string(), "./worker.js".to_string())]);
}

#[test]
fn the_text_of_an_error_is_made_in_one_place() {
    assert_eq!(error_text_copies(&www_js()), ["dom.js"], "use dom.js's errorText");
    let made_up = files(&[
        ("a.js", "const t = (err && err.message) || String(err);\n"),
        ("b.js", "this.error = err.message || String(err);\n"),
        ("c.js", "const s = `${err.message}`; new Error(String(err && err.message || err));\n"),
    ]);
    assert_eq!(error_text_copies(&made_up), ["a.js", "b.js"]);
}

/// The page shows and colours outcomes by the module's table (`env_info().outcomes`), so no
/// script spells an outcome's name.
#[test]
fn the_page_names_no_outcome_itself() {
    const OUTCOMES: [&str; 4] = ["Landed", "Crashed", "OutOfBounds", "TimeLimit"];
    let mut found = Vec::new();
    for (rel, src) in www_js() {
        for (tok, line) in lex(&src, true) {
            if let Tok::Str(s) = tok {
                if OUTCOMES.contains(&s.as_str()) {
                    found.push(format!("www/{rel}:{line}: '{s}'"));
                }
            }
        }
    }
    assert!(found.is_empty(), "outcome names written in www/ (take them from env_info().outcomes): {found:?}");
}

/// The opening tag of the element with id `id` in `html`.
fn tag_with_id<'a>(html: &'a str, id: &str) -> &'a str {
    let at = html.find(&format!("id=\"{id}\"")).unwrap_or_else(|| panic!("index.html has no element #{id}"));
    let start = html[..at].rfind('<').expect("an opening tag");
    let end = at + html[at..].find('>').expect("a closed tag");
    &html[start..=end]
}

#[test]
fn the_settings_form_takes_its_defaults_and_bounds_from_the_module() {
    let html = std::fs::read_to_string(root().join("www/index.html")).expect("www/index.html");
    for id in ["wind-power", "turbulence", "gravity"] {
        let tag = tag_with_id(&html, id);
        for attribute in [" value=", " min=", " max="] {
            assert!(!tag.contains(attribute), "#{id} writes{attribute}… itself (env_info gives it): {tag}");
        }
    }
    for id in ["continuous", "wind"] {
        assert!(!tag_with_id(&html, id).contains(" checked"), "#{id}'s default is env_info().default_config's");
    }
    let workers = tag_with_id(&html, "rollout-workers");
    assert!(!workers.contains(" max="), "the rollout workers' maximum is the module's: {workers}");
    assert!(!html.contains("1/50"), "the frame rate is the module's (env_info().fps)");
    // The finder reads what it is for.
    assert!(tag_with_id("<p><input id=\"gravity\" value=\"-10\"></p>", "gravity").contains(" value="));
}

#[test]
fn a_cycle_between_the_files_of_one_module_is_found_through_paths_and_reexports() {
    let tree = files(&[
        ("lib.rs", "pub mod agents; pub mod nn;"),
        ("agents/mod.rs", "pub mod dqn;\npub mod registry;\npub mod state;\npub use dqn::{Dqn, DqnConfig};\npub trait Agent {}\nfn build() { registry::info(); }\n"),
        ("agents/dqn.rs", "use super::Agent;\nuse super::state::Writer;\n"),
        ("agents/registry.rs", "use super::{Agent, Dqn};\n"),
        ("agents/state.rs", "use crate::nn::Net;\nfn f() { let i = super::registry::info(); }\n#[cfg(test)]\nmod tests { use super::*; use super::super::dqn::Dqn; }\n"),
        ("nn/mod.rs", "pub mod dense;\n"),
        ("nn/dense.rs", "use crate::agents::state;\n"),
    ]);
    let graph = file_graph(&tree);
    // The root (agents/mod.rs) is no node and `super::Agent` (defined in it) no edge; the test
    // module's `super::super::dqn` is an edge of its file; nn/dense.rs -> agents/state.rs crosses
    // modules (the module graph's business).
    assert_eq!(graph.keys().collect::<Vec<_>>(), ["agents/dqn.rs", "agents/registry.rs", "agents/state.rs", "nn/dense.rs"]);
    assert_eq!(graph["agents/state.rs"].keys().collect::<Vec<_>>(), ["agents/dqn.rs", "agents/registry.rs"]);
    assert!(graph["nn/dense.rs"].is_empty());
    assert_eq!(
        cycle_of(&graph),
        "agents/dqn.rs -> agents/state.rs (src/agents/dqn.rs:2) -> agents/dqn.rs (src/agents/state.rs:4)"
    );
    // Without the test module's import, the cycle left goes through the re-exported `Dqn`.
    let mut tree = tree;
    tree[4].1 = "fn f() { let i = super::registry::info(); }\n".into();
    assert_eq!(
        cycle_of(&file_graph(&tree)),
        "agents/dqn.rs -> agents/state.rs (src/agents/dqn.rs:2) -> agents/registry.rs (src/agents/state.rs:1) -> agents/dqn.rs (src/agents/registry.rs:1)"
    );
}
