//! Every `fourd` command the README and docs/cli.md show parses against the
//! real command line ([`Cli`]), so a renamed or removed option cannot stay
//! in the docs. A command is a line of a ```sh block that runs
//! `cargo run ... -p fourd-harness -- ARGS` or `fourd ARGS`, joined over
//! `\` continuations, up to a `#` comment.

use clap::Parser;
use fourd_harness::cmd::Cli;
use std::path::Path;

/// The argument vectors (after the program name) of every fourd command in
/// the ```sh blocks of `text`.
fn fourd_commands(text: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut in_sh = false;
    let mut pending = String::new();
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with("```") {
            in_sh = t == "```sh";
            continue;
        }
        if !in_sh {
            continue;
        }
        let code = t.split(" #").next().unwrap_or("").trim_end();
        if let Some(head) = code.strip_suffix('\\') {
            pending.push_str(head);
            pending.push(' ');
            continue;
        }
        pending.push_str(code);
        let cmd = std::mem::take(&mut pending);
        let words: Vec<String> = cmd.split_whitespace().map(String::from).collect();
        let args = if let Some(i) = words.iter().position(|w| w == "--") {
            if words.iter().any(|w| w == "fourd-harness") {
                Some(words[i + 1..].to_vec())
            } else {
                None
            }
        } else if words
            .first()
            .is_some_and(|w| w == "fourd" || w.ends_with("/fourd"))
        {
            Some(words[1..].to_vec())
        } else {
            None
        };
        if let Some(a) = args {
            out.push(a);
        }
    }
    out
}

fn check(doc: &str, at_least: usize) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(doc);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{doc}: {e}"));
    let cmds = fourd_commands(&text);
    assert!(
        cmds.len() >= at_least,
        "{doc}: found {} fourd commands, expected at least {at_least}",
        cmds.len()
    );
    let mut bad = Vec::new();
    for args in &cmds {
        let argv = std::iter::once("fourd".to_string()).chain(args.iter().cloned());
        if let Err(e) = Cli::try_parse_from(argv) {
            bad.push(format!("{doc}: `fourd {}`: {}", args.join(" "), e.kind()));
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn readme_commands_parse() {
    check("README.md", 1);
}

#[test]
fn cli_reference_commands_parse() {
    check("docs/cli.md", 10);
}

#[test]
fn a_wrong_option_is_caught() {
    let cmds = fourd_commands(
        "```sh\ncargo run -p fourd-harness -- demo \\\n  --no-such-flag  # x\n```\n",
    );
    assert_eq!(
        cmds,
        [vec!["demo".to_string(), "--no-such-flag".to_string()]]
    );
    let argv = ["fourd", "demo", "--no-such-flag"];
    assert!(Cli::try_parse_from(argv).is_err());
}
