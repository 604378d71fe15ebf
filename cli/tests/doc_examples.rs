//! Every `scr` command in the README's and the docs' shell examples parses with today's
//! command line: a renamed flag, a dropped subcommand or a bad value fails here, naming the
//! file and line of the example. (Running them is the other tests' job: most train or run
//! plans for minutes.)

use std::path::{Path, PathBuf};

use clap::Parser;
use scr_cli::cli::Cli;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The Markdown files of the user docs: the README, docs/ and its studies.
fn doc_files() -> Vec<PathBuf> {
    let mut files = vec![repo().join("README.md")];
    for dir in ["docs", "docs/studies"] {
        let mut found: Vec<PathBuf> = std::fs::read_dir(repo().join(dir))
            .unwrap_or_else(|e| panic!("{dir}: {e}"))
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "md"))
            .collect();
        found.sort();
        files.extend(found);
    }
    files
}

/// The shell lines of a Markdown text's `sh`/`bash`/`console` blocks, with their line
/// numbers; a line ending in `\` is joined with the next.
fn shell_lines(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut in_block = false;
    let mut pending: Option<(usize, String)> = None;
    for (i, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        if let Some(lang) = trimmed.strip_prefix("```") {
            in_block = !in_block && matches!(lang.trim(), "sh" | "bash" | "console" | "shell");
            continue;
        }
        if !in_block {
            continue;
        }
        let (start, mut joined) = pending.take().unwrap_or((i + 1, String::new()));
        let body = strip_comment(line);
        if let Some(head) = body.trim_end().strip_suffix('\\') {
            joined.push_str(head);
            joined.push(' ');
            pending = Some((start, joined));
        } else {
            joined.push_str(&body);
            out.push((start, joined));
        }
    }
    out
}

/// The line without its shell comment (a `#` that starts a word outside quotes).
fn strip_comment(line: &str) -> String {
    let (mut single, mut double) = (false, false);
    let mut prev = ' ';
    for (i, c) in line.char_indices() {
        match c {
            '\'' if !double => single = !single,
            '"' if !single => double = !double,
            '#' if !single && !double && prev.is_whitespace() => return line[..i].to_string(),
            _ => {}
        }
        prev = c;
    }
    line.to_string()
}

/// The `scr` invocations of one shell line (split at `;`, `&&`, `||` and `|`), as words.
fn scr_commands(line: &str) -> Vec<Vec<String>> {
    let Some(words) = shlex::split(line) else {
        return Vec::new();
    };
    words
        .split(|w| matches!(w.as_str(), ";" | "&&" | "||" | "|"))
        .filter(|c| c.first().is_some_and(|w| w == "scr"))
        // `...` stands for flags shown elsewhere: such an example is a sketch, not a command.
        .filter(|c| !c.iter().any(|w| w == "..."))
        .map(|c| c.to_vec())
        .collect()
}

#[test]
fn every_scr_command_in_the_docs_parses() {
    let mut checked = 0;
    let mut failures = Vec::new();
    for file in doc_files() {
        let text = std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        for (line, shell) in shell_lines(&text) {
            for words in scr_commands(&shell) {
                checked += 1;
                if let Err(e) = Cli::try_parse_from(&words) {
                    let shown = file.strip_prefix(repo()).unwrap_or(&file).display().to_string();
                    failures.push(format!("{shown}:{line}: `{}`\n{e}", words.join(" ")));
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {checked} examples fail:\n{}",
        failures.len(),
        failures.join("\n")
    );
    eprintln!("{checked} `scr` commands of the docs parse");
    // The docs show a few dozen commands; far fewer means the extraction broke.
    assert!(checked >= 20, "only {checked} `scr` commands found in the docs");
}

#[test]
fn the_extraction_joins_continuations_and_drops_comments() {
    let text = "text\n```sh\nscr plan --model a.scrmodel \\\n  --out p.json   # a comment\necho 'x # y'\n```\n";
    let lines = shell_lines(text);
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[0].0, 3);
    let words = scr_commands(&lines[0].1);
    assert_eq!(
        words,
        vec![vec!["scr", "plan", "--model", "a.scrmodel", "--out", "p.json"]]
    );
    assert_eq!(lines[1].1, "echo 'x # y'");
    // A bad flag is caught.
    assert!(Cli::try_parse_from(["scr", "plan", "--no-such-flag"]).is_err());
}
