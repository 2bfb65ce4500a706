//! The layers, held by tests rather than by the docs: the core names no I/O and links none,
//! no crate's modules import each other in a cycle, and no source file or function grows
//! past what a reader holds (`docs/design.md`, "Crates and layers").

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Every `.rs` file under `dir`, sorted.
fn sources(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display())) {
            let path = entry.expect("a directory entry").path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }
    out.sort();
    out
}

/// The code of a line: what comes before a `//` comment (a `//` inside a string literal
/// cuts the line short too, which only makes the checks below see less).
fn code(line: &str) -> &str {
    line.split("//").next().unwrap_or("")
}

/// What the core must not name: the operating system's clocks, files, sockets, threads and
/// environment, and the async runtime. Time comes in as an argument.
const FORBIDDEN: [&str; 8] = [
    "std::net",
    "std::fs",
    "std::thread",
    "std::env",
    "std::process",
    "tokio",
    "Instant::now",
    "SystemTime::now",
];

#[test]
fn the_core_names_no_clock_file_socket_or_runtime() {
    let mut found = Vec::new();
    for path in sources(&root().join("crates/core/src")) {
        let text = std::fs::read_to_string(&path).expect("a source file");
        for (i, line) in text.lines().enumerate() {
            let code = code(line);
            for name in FORBIDDEN {
                if code.contains(name) {
                    found.push(format!(
                        "{}:{}: {name}: {}",
                        path.display(),
                        i + 1,
                        line.trim()
                    ));
                }
            }
            // `use std::{fs, …}` names them too.
            if code.contains("std::{")
                && ["fs", "net", "thread", "env", "process"]
                    .iter()
                    .any(|m| code.split(['{', ',', '}', ' ']).any(|w| w == *m))
            {
                found.push(format!("{}:{}: {}", path.display(), i + 1, line.trim()));
            }
        }
    }
    assert!(
        found.is_empty(),
        "the core names I/O:\n{}",
        found.join("\n")
    );
}

/// `cargo tree` of the core's normal dependencies has no runtime, socket, plotting or
/// thread-pool crate in it.
#[test]
fn the_core_links_no_runtime_socket_plotting_or_thread_pool() {
    let out = std::process::Command::new(env!("CARGO"))
        .current_dir(root())
        .args([
            "tree",
            "-p",
            "rendezvous-core",
            "-e",
            "normal",
            "--prefix",
            "none",
            "--locked",
            "--offline",
        ])
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo tree failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tree = String::from_utf8_lossy(&out.stdout);
    let crates: BTreeSet<&str> = tree
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert!(crates.contains("clarabel"), "not the core's tree:\n{tree}");
    for banned in [
        "tokio",
        "mio",
        "socket2",
        "plotters",
        "rayon",
        "tokio-serial",
    ] {
        assert!(
            !crates.contains(banned),
            "rendezvous-core depends on {banned}:\n{tree}"
        );
    }
}

/// The crates `cargo tree` lists for `args` (one name each).
fn tree(args: &[&str]) -> BTreeSet<String> {
    let out = std::process::Command::new(env!("CARGO"))
        .current_dir(root())
        .args(["tree", "--prefix", "none", "--locked", "--offline"])
        .args(args)
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo tree failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect()
}

/// What the programs link needs no system C library beyond libc: no `-sys` crate (a
/// binding to one), no fontconfig or FreeType for the plots' text (plotters' `ab_glyph`
/// with the font in `crates/review/fonts/`), so that a cross-build for a companion computer
/// needs only a linker.
#[test]
fn nothing_linked_needs_a_system_c_library_beyond_libc() {
    let crates = tree(&["--workspace", "-e", "normal"]);
    assert!(
        crates.contains("plotters"),
        "not the workspace's tree: {crates:?}"
    );
    let bindings: Vec<&String> = crates
        .iter()
        .filter(|c| {
            c.ends_with("-sys") || ["font-kit", "freetype", "fontconfig"].contains(&c.as_str())
        })
        .collect();
    assert!(bindings.is_empty(), "links a C library: {bindings:?}");
}

/// A module path (`mission::drone`) for a source file of a crate rooted at `src`.
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file
        .strip_prefix(src)
        .expect("under src")
        .with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts
}

/// The modules each module of a crate refers to (`crate::a::b`, `crate::{a, b}`, and a
/// sibling through `super::x`), each resolved to the longest module that exists.
fn references(src: &Path) -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let files = sources(src);
    let modules: BTreeSet<Vec<String>> = files.iter().map(|f| module_of(src, f)).collect();
    let resolve = |path: Vec<String>| -> Option<Vec<String>> {
        (1..=path.len())
            .rev()
            .map(|k| path[..k].to_vec())
            .find(|p| modules.contains(p))
    };
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let mut out: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for file in &files {
        let me = module_of(src, file);
        let text = std::fs::read_to_string(file).expect("a source file");
        let code: String = text.lines().map(|l| format!("{}\n", code(l))).collect();
        let mut paths: Vec<Vec<String>> = Vec::new();
        for (i, _) in code.match_indices("crate::") {
            let rest = &code[i + "crate::".len()..];
            if let Some(group) = rest.strip_prefix('{') {
                let inner = group.split('}').next().unwrap_or("");
                for item in inner.split(',') {
                    let p: Vec<String> = item.trim().split("::").map(ident).collect();
                    paths.push(p);
                }
            } else {
                let p: Vec<String> = rest
                    .split("::")
                    .map(ident)
                    .take_while(|s| s.starts_with(|c: char| c.is_ascii_lowercase() || c == '_'))
                    .collect();
                paths.push(p);
            }
        }
        if let Some((_, parent)) = me.split_last() {
            for (i, _) in code.match_indices("super::") {
                let name = ident(&code[i + "super::".len()..]);
                let mut p = parent.to_vec();
                p.push(name);
                paths.push(p);
            }
        }
        let targets = out.entry(me.clone()).or_default();
        for p in paths {
            if let Some(t) = resolve(p.into_iter().filter(|s| !s.is_empty()).collect())
                && t != me
            {
                targets.insert(t);
            }
        }
    }
    out
}

/// The strongly connected groups of more than one node (Tarjan).
fn cycles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct State<'a> {
        edges: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        next: usize,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(s: &mut State<'a>, v: &'a str) {
        s.index.insert(v, s.next);
        s.low.insert(v, s.next);
        s.next += 1;
        s.stack.push(v);
        let edges = s.edges;
        for w in edges.get(v).into_iter().flatten() {
            if !s.index.contains_key(w.as_str()) {
                visit(s, w);
                let lw = s.low[w.as_str()];
                let lv = s.low.get_mut(v).expect("visited");
                *lv = (*lv).min(lw);
            } else if s.stack.contains(&w.as_str()) {
                let iw = s.index[w.as_str()];
                let lv = s.low.get_mut(v).expect("visited");
                *lv = (*lv).min(iw);
            }
        }
        if s.low[v] == s.index[v] {
            let mut group = Vec::new();
            while let Some(w) = s.stack.pop() {
                group.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if group.len() > 1 {
                group.sort();
                s.out.push(group);
            }
        }
    }
    let mut s = State {
        edges,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        next: 0,
        out: Vec::new(),
    };
    let nodes: Vec<&String> = edges
        .keys()
        .chain(edges.values().flatten())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    for v in nodes {
        if !s.index.contains_key(v.as_str()) {
            visit(&mut s, v);
        }
    }
    s.out
}

/// Among the children of every module of every crate, no two import each other, directly
/// or around a loop: a child may use its parent's items, and the parent its children's.
#[test]
fn no_crate_has_an_import_cycle_between_its_modules() {
    let crates = [
        "crates/core",
        "crates/daemon",
        "crates/sitl",
        "crates/review",
        "crates/bench",
        ".",
    ];
    let mut found = Vec::new();
    for krate in crates {
        let src = root().join(krate).join("src");
        let refs = references(&src);
        let parents: BTreeSet<Vec<String>> = refs
            .keys()
            .filter_map(|m| m.split_last().map(|(_, p)| p.to_vec()))
            .collect();
        for parent in parents {
            let depth = parent.len();
            let child = |m: &Vec<String>| -> Option<String> {
                (m.len() > depth && m[..depth] == parent[..]).then(|| m[depth].clone())
            };
            let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
            for (from, targets) in &refs {
                let Some(a) = child(from) else { continue };
                for t in targets {
                    if let Some(b) = child(t)
                        && b != a
                    {
                        edges.entry(a.clone()).or_default().insert(b);
                    }
                }
            }
            for group in cycles(&edges) {
                found.push(format!(
                    "{krate}: {}::{{{}}}",
                    parent.join("::"),
                    group.join(", ")
                ));
            }
        }
    }
    assert!(found.is_empty(), "import cycles:\n{}", found.join("\n"));
}

/// The cycle finder finds a cycle (a test that cannot fail proves nothing).
#[test]
fn the_cycle_finder_sees_a_loop_and_not_a_chain() {
    let edges = |pairs: &[(&str, &str)]| {
        let mut e: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (a, b) in pairs {
            e.entry(a.to_string()).or_default().insert(b.to_string());
        }
        e
    };
    assert_eq!(
        cycles(&edges(&[("a", "b"), ("b", "c"), ("c", "a"), ("c", "d")])),
        vec![vec!["a".to_string(), "b".to_string(), "c".to_string()]]
    );
    assert!(cycles(&edges(&[("a", "b"), ("b", "c"), ("a", "c")])).is_empty());
}

/// The longest a source file may be [lines].
const MAX_FILE_LINES: usize = 1000;
/// The longest a function may be [lines, signature to closing brace].
const MAX_FN_LINES: usize = 150;
/// Functions allowed to be longer, each for a reason: (file, function, why).
const LONG_FUNCTIONS: [(&str, &str, &str); 0] = [];

/// Every function in `text` with a body: (name, first line, lines). Braces are counted
/// outside comments, string and character literals; enough for rustfmt's layout.
fn functions(text: &str) -> Vec<(String, usize, usize)> {
    let bytes = text.as_bytes();
    let line_at = |i: usize| text[..i].matches('\n').count() + 1;
    let mut out = Vec::new();
    let mut search = 0;
    while let Some(found) = text[search..].find("fn ") {
        let at = search + found;
        search = at + 3;
        // `fn` as a keyword at the start of an item: only `pub`, `pub(…)`, `async`, `const`,
        // `unsafe` and whitespace before it on its line.
        let line_start = text[..at].rfind('\n').map_or(0, |i| i + 1);
        let before = text[line_start..at].trim();
        let item = before.split_whitespace().all(|w| {
            w == "pub" || w.starts_with("pub(") || ["async", "const", "unsafe"].contains(&w)
        });
        if !item {
            continue;
        }
        let name: String = text[at + 3..]
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        // The body opens at the first `{` outside the signature's parentheses; a `;` first
        // is a declaration without one.
        let mut i = at + 3;
        let mut parens = 0i32;
        let open = loop {
            match bytes.get(i) {
                None => break None,
                Some(b'(' | b'<' | b'[') => parens += 1,
                Some(b')' | b'>' | b']') if !text[..i].ends_with('-') => parens -= 1,
                Some(b';') if parens <= 0 => break None,
                Some(b'{') if parens <= 0 => break Some(i),
                _ => {}
            }
            i += 1;
        };
        let Some(open) = open else { continue };
        let mut depth = 0usize;
        let mut j = open;
        while j < bytes.len() {
            match bytes[j] {
                b'/' if bytes.get(j + 1) == Some(&b'/') => {
                    j = text[j..].find('\n').map_or(bytes.len(), |k| j + k);
                    continue;
                }
                b'r' if text[j..].starts_with("r#\"") || text[j..].starts_with("r\"") => {
                    let hashes = text[j + 1..].chars().take_while(|c| *c == '#').count();
                    let close = format!("\"{}", "#".repeat(hashes));
                    let body = j + 2 + hashes;
                    j = text[body..]
                        .find(&close)
                        .map_or(bytes.len(), |k| body + k + close.len());
                    continue;
                }
                b'"' => {
                    j += 1;
                    while j < bytes.len() && bytes[j] != b'"' {
                        j += if bytes[j] == b'\\' { 2 } else { 1 };
                    }
                }
                // A character literal ('{', '\'', '\n'), not a lifetime.
                b'\'' if bytes.get(j + 2) == Some(&b'\'') => j += 2,
                b'\'' if bytes.get(j + 1) == Some(&b'\\') => {
                    j += 2;
                    while j < bytes.len() && bytes[j] != b'\'' {
                        j += 1;
                    }
                }
                b'{' => depth += 1,
                b'}' => {
                    depth -= 1;
                    if depth == 0 {
                        break;
                    }
                }
                _ => {}
            }
            j += 1;
        }
        let first = line_at(at);
        out.push((name, first, line_at(j.min(bytes.len() - 1)) - first + 1));
    }
    out
}

/// Every crate's sources, the tests' and the fuzz targets'.
fn all_sources() -> Vec<PathBuf> {
    let mut files = Vec::new();
    for dir in ["src", "crates", "tests", "fuzz/fuzz_targets", "benches"] {
        let dir = root().join(dir);
        if dir.exists() {
            files.extend(sources(&dir));
        }
    }
    files
}

#[test]
fn no_source_file_or_function_is_longer_than_a_reader_holds() {
    let mut found = Vec::new();
    for path in all_sources() {
        let text = std::fs::read_to_string(&path).expect("a source file");
        let rel = path.strip_prefix(root()).expect("under the root");
        let lines = text.lines().count();
        if lines > MAX_FILE_LINES {
            found.push(format!("{}: {lines} lines", rel.display()));
        }
        for (name, line, n) in functions(&text) {
            let allowed = LONG_FUNCTIONS
                .iter()
                .any(|(f, n, _)| rel == Path::new(f) && *n == name);
            if n > MAX_FN_LINES && !allowed {
                found.push(format!("{}:{line}: fn {name}: {n} lines", rel.display()));
            }
        }
    }
    assert!(
        found.is_empty(),
        "longer than {MAX_FILE_LINES} lines a file or {MAX_FN_LINES} a function:\n{}",
        found.join("\n")
    );
}

/// The measure sees a function's whole body, and not a brace in a string or a character.
#[test]
fn the_function_measure_counts_bodies_not_braces_in_literals() {
    let text = "fn a() {\n    let s = \"}\";\n    let c = '}';\n    // }\n    if x {\n    }\n}\n\npub(crate) fn b<'a>(x: &'a str) -> Vec<u8>\nwhere\n    u8: Copy,\n{\n    vec![]\n}\n\nfn decl();\n";
    assert_eq!(
        functions(text),
        vec![("a".to_string(), 1, 7), ("b".to_string(), 9, 6)]
    );
}
