//! Every `fourd` subcommand and every one of their options has help text:
//! walks the clap command tree of [`Cli`] (what `fourd --help` and `fourd
//! SUBCOMMAND --help` print) and fails naming each one without.

use clap::CommandFactory;
use fourd_harness::cmd::Cli;

/// `path: what` for every subcommand (recursively) or argument of `cmd`
/// without help text.
fn missing_help(cmd: &clap::Command, path: &str, out: &mut Vec<String>) {
    for arg in cmd.get_arguments() {
        let id = arg.get_id().as_str();
        // clap's own --help / --version carry their help.
        if id == "help" || id == "version" {
            continue;
        }
        let text = arg
            .get_help()
            .or(arg.get_long_help())
            .map(|h| h.to_string());
        if text.as_deref().is_none_or(|t| t.trim().is_empty()) {
            out.push(format!("{path}: argument {id} has no help text"));
        }
    }
    for sub in cmd.get_subcommands() {
        let name = format!("{path} {}", sub.get_name());
        if sub.get_name() == "help" {
            continue;
        }
        let about = sub
            .get_about()
            .or(sub.get_long_about())
            .map(|h| h.to_string());
        if about.as_deref().is_none_or(|t| t.trim().is_empty()) {
            out.push(format!("{name}: subcommand has no help text"));
        }
        missing_help(sub, &name, out);
    }
}

#[test]
fn every_subcommand_and_option_has_help_text() {
    let cmd = Cli::command();
    cmd.clone().debug_assert();
    let mut missing = Vec::new();
    missing_help(&cmd, "fourd", &mut missing);
    assert!(missing.is_empty(), "{}", missing.join("\n"));
    // The walk saw the whole tree: all ten subcommands, with options.
    let subs: Vec<&str> = cmd.get_subcommands().map(|s| s.get_name()).collect();
    for want in [
        "init-model",
        "config",
        "calibrate",
        "metrics",
        "eval",
        "demo",
        "golden",
        "firmware-expect",
        "sim",
        "trace",
    ] {
        assert!(subs.contains(&want), "no subcommand {want} in {subs:?}");
    }
    let calibrate = cmd
        .find_subcommand("calibrate")
        .expect("calibrate subcommand");
    assert!(calibrate.get_arguments().count() >= 12);
}

#[test]
fn the_walk_catches_an_option_without_help() {
    #[derive(clap::Parser)]
    struct Bad {
        #[arg(long)]
        quiet: bool,
    }
    let mut missing = Vec::new();
    missing_help(&Bad::command(), "bad", &mut missing);
    assert_eq!(missing, ["bad: argument quiet has no help text"]);
}
