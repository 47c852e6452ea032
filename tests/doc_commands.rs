//! Every command in README.md and docs/*.md still runs. The `sh` code blocks are read line by line
//! (a trailing `\` joins lines, `# …` is a comment) and each command is judged by what it costs:
//!
//! - cheap `lunar` commands (`demos record`, `demos info`, `eval`, `export`, `forward`,
//!   `tune --print-space`) whose input files exist are **run** as written, one scratch folder per
//!   document, so a file an earlier command of the same document wrote is there for the next one;
//! - the others (training, experiments, benchmarks, and cheap ones whose inputs a training command
//!   would have written) are **parsed**: run with `--check-args`, which reads and checks every
//!   option as the command does and stops before any work;
//! - `echo … > file` is run (the documents write small config files that way);
//! - `./build.sh X`, `tools/…` scripts and `cargo …` are **looked at** only: the subcommand is one
//!   `build.sh` knows, the script exists (they take minutes, or a Python environment).
//!
//! Optional parts written `[--flag value]` are left out, and the report says so. The test prints
//! what was run, parsed and looked at, and fails on any command that no longer works.
#![cfg(not(target_arch = "wasm32"))]

mod cli_support;

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// One command of a document: where it is, and its words.
#[derive(Debug)]
struct DocCommand {
    at: String,
    text: String,
    /// `[…]` parts were left out.
    optional_left_out: bool,
}

/// The commands of the `sh` blocks of one markdown text.
fn commands(doc: &str, markdown: &str) -> Vec<DocCommand> {
    let mut out = Vec::new();
    let mut in_sh = None::<bool>;
    let mut pending: Option<(usize, String)> = None;
    for (i, line) in markdown.lines().enumerate() {
        let trimmed = line.trim_start();
        if let Some(lang) = trimmed.strip_prefix("```") {
            in_sh = match in_sh {
                None => Some(matches!(lang.trim(), "sh" | "bash" | "shell")),
                Some(_) => None,
            };
            continue;
        }
        if in_sh != Some(true) {
            continue;
        }
        let code = strip_comment(line).trim().to_string();
        let (start, mut text) = pending.take().unwrap_or((i + 1, String::new()));
        if !text.is_empty() {
            text.push(' ');
        }
        if let Some(head) = code.strip_suffix('\\') {
            text.push_str(head.trim());
            pending = Some((start, text));
            continue;
        }
        text.push_str(&code);
        if text.is_empty() {
            continue;
        }
        let (text, optional_left_out) = without_optional(&text);
        out.push(DocCommand { at: format!("{doc}:{start}"), text, optional_left_out });
    }
    out
}

/// The line without its `# comment` (a `#` at the start or after a space, outside quotes).
fn strip_comment(line: &str) -> &str {
    let mut quote = None;
    let mut prev = ' ';
    for (i, c) in line.char_indices() {
        match (quote, c) {
            (None, '\'' | '"') => quote = Some(c),
            (Some(q), _) if c == q => quote = None,
            (None, '#') if prev.is_whitespace() => return &line[..i],
            _ => {}
        }
        prev = c;
    }
    line
}

/// The command with its `[…]` groups left out.
fn without_optional(text: &str) -> (String, bool) {
    let mut out = String::new();
    let mut depth = 0;
    let mut left_out = false;
    for c in text.chars() {
        match c {
            '[' if !out.ends_with('\'') => {
                depth += 1;
                left_out = true;
            }
            ']' if depth > 0 => depth -= 1,
            _ if depth == 0 => out.push(c),
            _ => {}
        }
    }
    (out.split_whitespace().collect::<Vec<_>>().join(" "), left_out)
}

#[derive(Debug, PartialEq)]
enum Verdict {
    Ran,
    Parsed(&'static str),
    LookedAt(&'static str),
    Failed(String),
}

/// Options whose value is a file the command reads.
const INPUT_OPTIONS: [&str; 8] = ["--weights", "--demos", "--resume", "--expert", "--config", "--obs", "--space", "--reward-weights"];
/// Options whose value is a file or folder the command writes.
const OUTPUT_OPTIONS: [&str; 6] = ["--out", "--out-dir", "--sb3", "--svg", "--checkpoint", "--figures"];
/// Commands that take seconds at most with the documents' arguments.
const CHEAP: [&str; 5] = ["demos record", "demos info", "eval", "export", "forward"];

fn value_of<'a>(words: &'a [&'a str], option: &str) -> Option<&'a str> {
    words.iter().position(|w| *w == option).and_then(|i| words.get(i + 1)).copied().filter(|v| !v.starts_with("--"))
}

fn judge(command: &DocCommand, dir: &Path) -> Verdict {
    let words: Vec<&str> = command.text.split_whitespace().collect();
    match words[0] {
        "lunar" => judge_lunar(&words, dir),
        "echo" if command.text.contains('>') => {
            let ok = Command::new("sh").arg("-c").arg(&command.text).current_dir(dir).status().is_ok_and(|s| s.success());
            if ok { Verdict::Ran } else { Verdict::Failed("the shell could not run it".into()) }
        }
        "./build.sh" => {
            let script = std::fs::read_to_string(root().join("build.sh")).expect("build.sh");
            let sub = words.get(1).copied().unwrap_or("");
            // build.sh dispatches on `case "$cmd" in … name) …` (alternatives `a|b)`).
            let known = script.lines().any(|l| {
                let l = l.trim();
                l.split_once(')').is_some_and(|(names, _)| !names.contains(' ') && names.split('|').any(|n| n == sub))
            });
            if known { Verdict::LookedAt("build.sh has this subcommand (it takes minutes)") } else { Verdict::Failed(format!("build.sh has no subcommand `{sub}`")) }
        }
        "cargo" => Verdict::LookedAt("cargo (not run: a build)"),
        w if w.starts_with("tools/") => {
            if root().join(w).is_file() { Verdict::LookedAt("the script exists (it needs its Python environment)") } else { Verdict::Failed(format!("there is no {w}")) }
        }
        "wait" => Verdict::LookedAt("shell"),
        w if w.contains('=') && !w.starts_with('-') => Verdict::LookedAt("a shell variable"),
        w => Verdict::Failed(format!("`{w}`: not a command this check knows")),
    }
}

fn judge_lunar(words: &[&str], dir: &Path) -> Verdict {
    let args: Vec<&str> = words[1..].to_vec();
    let sub = match args.first() {
        Some(&("demos" | "bench")) => format!("{} {}", args[0], args.get(1).copied().unwrap_or("")),
        Some(w) => w.to_string(),
        None => String::new(),
    };
    let print_space = sub == "tune" && args.contains(&"--print-space");
    let inputs_exist = INPUT_OPTIONS.iter().filter_map(|o| value_of(&args, o)).filter(|v| v.contains('.')).all(|v| dir.join(v).exists());
    let writes_inside = OUTPUT_OPTIONS.iter().filter_map(|o| value_of(&args, o)).all(|v| !v.contains('/'));
    let cheap = CHEAP.contains(&sub.as_str()) || print_space;
    if cheap && inputs_exist && writes_inside {
        let (ok, out) = cli_support::lunar(dir, &args);
        return if ok { Verdict::Ran } else { Verdict::Failed(last_line(&out)) };
    }
    let mut checked = args.clone();
    checked.push("--check-args");
    let (ok, out) = cli_support::lunar(dir, &checked);
    if !ok {
        return Verdict::Failed(last_line(&out));
    }
    Verdict::Parsed(if !cheap {
        "training or a benchmark"
    } else if !inputs_exist {
        "its input comes from a command that was only parsed, or from the reader"
    } else {
        "it writes outside its folder"
    })
}

fn last_line(out: &str) -> String {
    out.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("(no output)").to_string()
}

#[test]
fn every_command_in_the_readme_and_the_docs_runs() {
    let mut docs = vec![root().join("README.md")];
    let mut in_docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs")).expect("docs/").map(|e| e.expect("an entry").path()).collect();
    in_docs.retain(|p| p.extension().is_some_and(|e| e == "md"));
    in_docs.sort();
    docs.extend(in_docs);

    let (mut ran, mut parsed, mut looked, mut failed) = (0, 0, 0, Vec::new());
    for path in &docs {
        let name = path.strip_prefix(root()).expect("under the root").to_string_lossy().replace('\\', "/");
        let text = std::fs::read_to_string(path).expect("a readable document");
        let list = commands(&name, &text);
        if list.is_empty() {
            continue;
        }
        let dir = cli_support::scratch("doc_commands", &name.replace(['/', '.'], "-"));
        for command in &list {
            let verdict = judge(command, &dir);
            let note = if command.optional_left_out { " ([…] left out)" } else { "" };
            match &verdict {
                Verdict::Ran => ran += 1,
                Verdict::Parsed(_) => parsed += 1,
                Verdict::LookedAt(_) => looked += 1,
                Verdict::Failed(why) => failed.push(format!("{}: `{}`: {why}", command.at, command.text)),
            }
            let what = match &verdict {
                Verdict::Ran => "ran".to_string(),
                Verdict::Parsed(why) => format!("parsed ({why})"),
                Verdict::LookedAt(why) => format!("looked at ({why})"),
                Verdict::Failed(why) => format!("FAILED: {why}"),
            };
            println!("{}: {what}{note}: {}", command.at, command.text);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    println!("{ran} ran, {parsed} parsed, {looked} looked at, {} failed", failed.len());
    assert!(ran > 0 && parsed > 0, "the check found too few commands to judge: is the reader broken?");
    assert!(failed.is_empty(), "commands in the documents that no longer work:\n{}", failed.join("\n"));
}

#[test]
fn the_reader_joins_lines_drops_comments_and_leaves_optional_parts_out() {
    let doc = "text `lunar no`\n```sh\nlunar eval --weights a.safetensors   # a comment\n\
               lunar tune --agent ppo \\\n    --out-dir t [--seed 0]\necho '{\"a\": 1}' > a.json # b\n```\n```text\nlunar not-sh\n```\n";
    let got = commands("d.md", doc);
    let texts: Vec<(&str, &str, bool)> = got.iter().map(|c| (c.at.as_str(), c.text.as_str(), c.optional_left_out)).collect();
    assert_eq!(
        texts,
        [
            ("d.md:3", "lunar eval --weights a.safetensors", false),
            ("d.md:4", "lunar tune --agent ppo --out-dir t", true),
            ("d.md:6", "echo '{\"a\": 1}' > a.json", false),
        ]
    );
}

#[test]
fn a_misspelt_option_fails_the_check_and_a_long_command_is_only_parsed() {
    let dir = cli_support::scratch("doc_commands", "judge");
    let judged = |text: &str| judge(&DocCommand { at: "t".into(), text: text.into(), optional_left_out: false }, &dir);
    assert!(matches!(judged("lunar train --agent ppo --stepz 1000 --out p.safetensors"), Verdict::Failed(why) if why.contains("--stepz")));
    assert!(matches!(judged("lunar train --agent ppo --steps 100000000 --out p.safetensors"), Verdict::Parsed(_)));
    assert!(!dir.join("p.safetensors").exists(), "a parsed command wrote its output");
    assert_eq!(judged("lunar demos record --expert heuristic --episodes 2 --out d.safetensors"), Verdict::Ran);
    assert_eq!(judged("lunar demos info --demos d.safetensors"), Verdict::Ran);
    assert!(matches!(judged("./build.sh no-such-step"), Verdict::Failed(_)));
    let _ = std::fs::remove_dir_all(&dir);
}
